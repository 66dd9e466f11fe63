//! Where a measurement was made, for the lines that benchmarks print and the summaries
//! that runs write: the machine (the same code's step time differs by 2x between CPUs of
//! one kind of VM), the source commit and the UTC date. Every part degrades to
//! "unknown" where it cannot be read (other systems, no git); nothing here fails.

use std::path::Path;
use std::process::Command;
use std::time::{SystemTime, UNIX_EPOCH};

/// The CPU model, the number of logical CPUs this process may use, and the last-level
/// cache, from Linux's `/proc/cpuinfo` and `/sys`, e.g. "AMD EPYC, 2 logical CPUs,
/// last-level cache L3 8192K".
pub fn machine() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find_map(|line| line.strip_prefix("model name"))
                .and_then(|rest| rest.split_once(':'))
                .map(|(_, name)| name.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".to_owned());
    let cpus = std::thread::available_parallelism()
        .map_or_else(|_| "unknown".to_owned(), |n| n.to_string());
    // The highest cache level of CPU 0.
    let cache = (0..8)
        .filter_map(|i| {
            let dir = format!("/sys/devices/system/cpu/cpu0/cache/index{i}");
            let level = std::fs::read_to_string(format!("{dir}/level")).ok()?;
            let size = std::fs::read_to_string(format!("{dir}/size")).ok()?;
            Some((level.trim().parse::<u32>().ok()?, size.trim().to_owned()))
        })
        .max_by_key(|(level, _)| *level)
        .map_or_else(
            || "unknown".to_owned(),
            |(level, size)| format!("L{level} {size}"),
        );
    format!("{model}, {cpus} logical CPUs, last-level cache {cache}")
}

/// The commit checked out in the git work tree at `dir`, abbreviated, with "-dirty"
/// when tracked files differ from it; "unknown" without git or outside a work tree.
pub fn commit(dir: &Path) -> String {
    let git = |args: &[&str]| {
        Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    let Some(head) = git(&["rev-parse", "--short=12", "HEAD"]) else {
        return "unknown".to_owned();
    };
    match git(&["status", "--porcelain", "--untracked-files=no"]) {
        Some(changes) if changes.is_empty() => head,
        Some(_) => format!("{head}-dirty"),
        None => head,
    }
}

/// Today's date in UTC as `YYYY-MM-DD`.
pub fn utc_date() -> String {
    let days = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() / 86_400);
    let (y, m, d) = civil_from_days(days as i64);
    format!("{y:04}-{m:02}-{d:02}")
}

/// The proleptic Gregorian date of `days` since 1970-01-01 (Howard Hinnant's
/// `civil_from_days`).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(59), (1970, 3, 1));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        assert_eq!(civil_from_days(20_810), (2026, 12, 23));
        assert_eq!(civil_from_days(-1), (1969, 12, 31));
    }

    #[test]
    fn machine_and_commit_never_fail() {
        assert!(machine().contains("logical CPUs"));
        let here = commit(Path::new(env!("CARGO_MANIFEST_DIR")));
        assert!(!here.is_empty());
        assert_eq!(commit(Path::new("/nonexistent/dir")), "unknown");
    }
}
