//! A texture as OpenGL samples it for MuJoCo: a mip chain made by 2x2 box filtering
//! (`glGenerateMipmap`), repeat wrapping, bilinear filtering within a level and linear
//! blending between levels (`GL_LINEAR_MIPMAP_LINEAR`; `GL_LINEAR` when magnified).

use image::RgbImage;

/// The levels of a texture, level 0 the image itself (row 0 its top row, which OpenGL
/// reads as t = 0).
#[derive(Debug, Clone)]
pub struct MipChain {
    levels: Vec<Level>,
}

#[derive(Debug, Clone)]
struct Level {
    width: usize,
    height: usize,
    /// RGB per texel, row-major, 0..=255.
    texels: Vec<[u8; 3]>,
}

impl Level {
    /// Bilinear sample at texture coordinates (s, t), repeat wrapping.
    fn bilinear(&self, s: f64, t: f64) -> [f64; 3] {
        let x = s * self.width as f64 - 0.5;
        let y = t * self.height as f64 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let wrap = |i: f64, n: usize| {
            let i = (i as i64).rem_euclid(n as i64) as usize;
            [i, if i + 1 == n { 0 } else { i + 1 }]
        };
        let ([x0, x1], [y0, y1]) = (wrap(x0, self.width), wrap(y0, self.height));
        let texel = |x: usize, y: usize| self.texels[y * self.width + x].map(f64::from);
        let (a, b) = (texel(x0, y0), texel(x1, y0));
        let (c, d) = (texel(x0, y1), texel(x1, y1));
        [0, 1, 2].map(|k| {
            let top = a[k] + (b[k] - a[k]) * fx;
            let bottom = c[k] + (d[k] - c[k]) * fx;
            top + (bottom - top) * fy
        })
    }

    /// The next level: each texel the rounded mean of a 2x2 block (a 1-texel side stays).
    fn halved(&self) -> Level {
        let width = (self.width / 2).max(1);
        let height = (self.height / 2).max(1);
        let mut texels = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                let xs = [2 * x, (2 * x + 1).min(self.width - 1)];
                let ys = [2 * y, (2 * y + 1).min(self.height - 1)];
                let mut sum = [0u32; 3];
                for &yy in &ys {
                    for &xx in &xs {
                        let t = self.texels[yy * self.width + xx];
                        (0..3).for_each(|k| sum[k] += u32::from(t[k]));
                    }
                }
                texels.push(sum.map(|s| ((s + 2) / 4) as u8));
            }
        }
        Level {
            width,
            height,
            texels,
        }
    }
}

impl MipChain {
    /// The chain of `image`, down to one texel.
    pub fn new(image: RgbImage) -> Self {
        let (width, height) = (image.width() as usize, image.height() as usize);
        let texels = image.pixels().map(|p| p.0).collect();
        let mut levels = vec![Level {
            width,
            height,
            texels,
        }];
        while levels.last().is_some_and(|l| l.width > 1 || l.height > 1) {
            let next = levels.last().expect("not empty").halved();
            levels.push(next);
        }
        Self { levels }
    }

    /// Level 0's width and height, texels.
    pub fn size(&self) -> (usize, usize) {
        (self.levels[0].width, self.levels[0].height)
    }

    /// The colour (0..=255 per channel, unrounded) at texture coordinates (s, t) and
    /// level of detail `lod` (log2 of texels per pixel; <= 0 magnifies).
    pub fn sample(&self, s: f64, t: f64, lod: f64) -> [f64; 3] {
        if lod.is_nan() || lod <= 0.0 {
            return self.levels[0].bilinear(s, t);
        }
        let last = self.levels.len() - 1;
        let level = (lod.floor() as usize).min(last);
        if level == last {
            return self.levels[last].bilinear(s, t);
        }
        let f = lod - lod.floor();
        let (a, b) = (
            self.levels[level].bilinear(s, t),
            self.levels[level + 1].bilinear(s, t),
        );
        [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * f)
    }
}

/// llvmpipe's log2 for the level of detail: exact at powers of two and linear between
/// them (`floor(log2 x) - 1 + x / 2^floor(log2 x)`).
pub fn fast_log2(x: f64) -> f64 {
    if x <= 0.0 || x.is_nan() {
        return f64::NEG_INFINITY;
    }
    let e = if x.is_normal() {
        // The binary exponent: floor(log2 x), without rounding near powers of two.
        ((x.to_bits() >> 52) & 0x7ff) as i32 - 1023
    } else {
        x.log2().floor() as i32
    };
    f64::from(e) - 1.0 + x / f64::from(e).exp2()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(n: u32) -> RgbImage {
        RgbImage::from_fn(n, n, |x, y| {
            let v = if (x + y) % 2 == 0 { 255 } else { 0 };
            image::Rgb([v, v, v])
        })
    }

    #[test]
    fn levels_halve_to_one_texel_and_average() {
        let chain = MipChain::new(checker(8));
        assert_eq!(chain.levels.len(), 4);
        assert_eq!(chain.levels[3].texels, vec![[128, 128, 128]]);
        // At texel centres level 0 returns the texel; far minified it is the mean.
        assert_eq!(chain.sample(0.5 / 8.0, 0.5 / 8.0, 0.0), [255.0; 3]);
        assert_eq!(chain.sample(1.5 / 8.0, 0.5 / 8.0, -1.0), [0.0; 3]);
        assert_eq!(chain.sample(0.3, 0.7, 10.0), [128.0; 3]);
        // Repeat wrapping: s and s + 1 sample alike.
        let (a, b) = (chain.sample(0.2, 0.4, 0.5), chain.sample(1.2, -0.6, 0.5));
        assert!(
            a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-9),
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn the_fast_log2_is_exact_at_powers_of_two_and_linear_between() {
        for k in -3..6 {
            let x = f64::from(k).exp2();
            assert_eq!(fast_log2(x), f64::from(k));
        }
        assert!((fast_log2(3.0) - 1.5).abs() < 1e-12);
    }
}
