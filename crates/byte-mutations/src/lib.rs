//! Inputs for the parsers' property tests (issue 22): arbitrary bytes, and valid files
//! damaged the way files get damaged (cut short, bytes flipped, ranges dropped, repeated
//! or spliced in), so that every parser is shown to return an error or a valid result,
//! never to panic or hang.
//!
//! A test takes [`config`] (10,000 cases, no regression files written into the source
//! tree) and [`damaged`] over one or more valid files.

use proptest::prelude::*;
use proptest::test_runner::Config;

/// Cases per property: 10,000, as issue 22 asks of every parser.
pub const CASES: u32 = 10_000;

/// The runner configuration of every parser property: [`CASES`] cases, and no failure
/// file written beside the sources (a failure prints its minimal input instead).
pub fn config() -> Config {
    Config {
        cases: CASES,
        failure_persistence: None,
        ..Config::default()
    }
}

/// One way to damage a file.
#[derive(Debug, Clone)]
enum Damage {
    /// Cut the file at this fraction of its length.
    Truncate(f64),
    /// Replace the byte at this fraction with this one.
    Set(f64, u8),
    /// Flip one bit of the byte at this fraction.
    Flip(f64, u8),
    /// Insert these bytes at this fraction.
    Insert(f64, Vec<u8>),
    /// Remove up to this many bytes from this fraction on.
    Remove(f64, usize),
    /// Copy up to this many bytes from the first fraction to the second.
    Repeat(f64, usize, f64),
}

fn at(bytes: &[u8], fraction: f64) -> usize {
    ((bytes.len() as f64 * fraction) as usize).min(bytes.len())
}

impl Damage {
    fn apply(&self, bytes: &mut Vec<u8>) {
        match self {
            Damage::Truncate(f) => {
                let cut = at(bytes, *f);
                bytes.truncate(cut);
            }
            Damage::Set(f, b) => {
                let i = at(bytes, *f);
                if let Some(x) = bytes.get_mut(i) {
                    *x = *b;
                }
            }
            Damage::Flip(f, bit) => {
                let i = at(bytes, *f);
                if let Some(x) = bytes.get_mut(i) {
                    *x ^= 1 << (bit % 8);
                }
            }
            Damage::Insert(f, extra) => {
                let i = at(bytes, *f);
                bytes.splice(i..i, extra.iter().copied());
            }
            Damage::Remove(f, n) => {
                let i = at(bytes, *f);
                let end = (i + n).min(bytes.len());
                bytes.drain(i..end);
            }
            Damage::Repeat(from, n, to) => {
                let i = at(bytes, *from);
                let end = (i + n).min(bytes.len());
                let piece = bytes[i..end].to_vec();
                let j = at(bytes, *to);
                bytes.splice(j..j, piece);
            }
        }
    }
}

fn damage() -> impl Strategy<Value = Damage> {
    let f = 0.0..1.0f64;
    // Text formats break on their delimiters: splice those in often.
    let token = prop_oneof![
        proptest::collection::vec(any::<u8>(), 1..8),
        proptest::sample::select(vec![
            b"\n".to_vec(),
            b" ".to_vec(),
            b"\"".to_vec(),
            b"[".to_vec(),
            b"{".to_vec(),
            b"-".to_vec(),
            b"/".to_vec(),
            b"nan".to_vec(),
            b"1e999".to_vec(),
            b"-0".to_vec(),
            b"18446744073709551616".to_vec(),
            vec![0xFF, 0xD9],
            vec![0xFF],
            vec![0],
        ]),
    ];
    prop_oneof![
        1 => f.clone().prop_map(Damage::Truncate),
        3 => (f.clone(), any::<u8>()).prop_map(|(f, b)| Damage::Set(f, b)),
        3 => (f.clone(), any::<u8>()).prop_map(|(f, b)| Damage::Flip(f, b)),
        2 => (f.clone(), token).prop_map(|(f, t)| Damage::Insert(f, t)),
        2 => (f.clone(), 1..64usize).prop_map(|(f, n)| Damage::Remove(f, n)),
        1 => (f.clone(), 1..256usize, f).prop_map(|(a, n, b)| Damage::Repeat(a, n, b)),
    ]
}

/// Arbitrary bytes (up to 4 KiB) half of the time; otherwise one of `valid`, damaged
/// one to eight times (once in half of these).
pub fn damaged(valid: Vec<Vec<u8>>) -> impl Strategy<Value = Vec<u8>> {
    assert!(!valid.is_empty(), "give at least one valid file");
    let valid = std::sync::Arc::new(valid);
    let n = valid.len();
    // Mostly one or two damages, so that many inputs stay close to valid.
    let count = prop_oneof![5 => 1..=1usize, 3 => 2..=3usize, 2 => 4..=8usize];
    let damages = count.prop_flat_map(|k| proptest::collection::vec(damage(), k));
    let mutated = (0..n, damages).prop_map(move |(i, damages)| {
        let mut bytes = valid[i].clone();
        for d in &damages {
            d.apply(&mut bytes);
        }
        bytes
    });
    prop_oneof![proptest::collection::vec(any::<u8>(), 0..4096), mutated]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;

    /// The strategy yields both untouched-looking and heavily changed inputs: most
    /// mutated inputs differ from the valid file, and some keep most of it.
    #[test]
    fn damaged_inputs_differ_from_the_valid_file() {
        let valid = b"name = \"quick\"\n[objects]\nsource = \"builtin\"\n".to_vec();
        let strategy = damaged(vec![valid.clone()]);
        let mut runner = TestRunner::deterministic();
        let samples: Vec<Vec<u8>> = (0..2000)
            .map(|_| strategy.new_tree(&mut runner).unwrap().current())
            .collect();
        let changed = samples.iter().filter(|s| **s != valid).count();
        let near = samples
            .iter()
            .filter(|s| **s != valid && s.len().abs_diff(valid.len()) < 16)
            .count();
        assert!(changed > 1900, "{changed} of 2000 changed");
        assert!(near > 400, "{near} of 2000 close to the valid file");
    }
}
