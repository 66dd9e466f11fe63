//! The colour of the centre pixel (ALGORITHM.md 2.5).

/// `skimage.color.rgb2hsv` of one 8-bit RGB pixel: each component in [0, 1], hue in
/// [0, 1) and 0 for greys (ALGORITHM.md 2.5).
pub fn rgb_to_hsv(rgb: [u8; 3]) -> [f64; 3] {
    let [r, g, b] = rgb.map(|c| f64::from(c) / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    if delta == 0.0 {
        return [0.0, 0.0, max];
    }
    // skimage assigns red, then green, then blue, each overwriting the last: on a tie the
    // later channel wins (the value is the same either way).
    let sector = if b == max {
        4.0 + (r - g) / delta
    } else if g == max {
        2.0 + (b - r) / delta
    } else {
        (g - b) / delta
    };
    [(sector / 6.0).rem_euclid(1.0), delta / max, max]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(rgb: [u8; 3], expected: [f64; 3]) {
        let hsv = rgb_to_hsv(rgb);
        for (got, want) in hsv.iter().zip(expected) {
            assert!(
                (got - want).abs() < 1e-12,
                "{rgb:?}: {hsv:?} vs {expected:?}"
            );
        }
    }

    #[test]
    fn matches_skimage() {
        check([255, 0, 0], [0.0, 1.0, 1.0]);
        check([0, 255, 0], [1.0 / 3.0, 1.0, 1.0]);
        check([0, 0, 255], [2.0 / 3.0, 1.0, 1.0]);
        check([255, 255, 0], [1.0 / 6.0, 1.0, 1.0]);
        check([255, 0, 255], [5.0 / 6.0, 1.0, 1.0]);
        check([128, 128, 128], [0.0, 0.0, 128.0 / 255.0]);
        check([0, 0, 0], [0.0, 0.0, 0.0]);
        // Red max with g < b wraps: (g - b) / delta = -128/255, divided by 6, mod 1.
        check([255, 0, 128], [1.0 - 128.0 / 255.0 / 6.0, 1.0, 1.0]);
        // Blue max: 4 + (0.2 - 0.4) / 0.6, divided by 6.
        check([51, 102, 204], [(4.0 - 1.0 / 3.0) / 6.0, 0.75, 0.8]);
    }
}
