//! Procedural, high-contrast, colourful textures for posters and salient objects.
//!
//! The attention model was trained on natural images (OSIE), where people look at faces, text
//! and objects that stand out by contrast and colour. Plain grey walls and floors make these
//! patterns the salient regions of a simulated frame.

/// An 8-bit sRGB colour.
pub type Rgb = [u8; 3];

/// A procedural pattern over texture coordinates (u, v) in [0, 1]^2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pattern {
    /// `cells` x `cells` checkerboard of colours 0 and 1.
    Checker { cells: u32 },
    /// Concentric rings alternating colours 0 and 1, a bull's eye in colour 2.
    Rings { count: u32 },
    /// A cartoon face: head in colour 1 on colour 0, eyes and mouth in colour 2.
    Face,
    /// Lines of dark word-like blocks (colour 2) on a light page (colour 0), a title bar in
    /// colour 1. `seed` varies the word lengths.
    Text { seed: u32 },
    /// Diagonal stripes of colours 0 and 1 (hazard-sign like).
    Stripes { count: u32 },
}

/// Integer hash to [0, 1) used for deterministic per-cell variation.
fn hash01(a: u32, b: u32, c: u32) -> f64 {
    let mut h = a
        .wrapping_mul(0x9E37_79B1)
        .wrapping_add(b.wrapping_mul(0x85EB_CA77))
        .wrapping_add(c.wrapping_mul(0xC2B2_AE3D));
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297A_2D39);
    h ^= h >> 15;
    f64::from(h) / 4_294_967_296.0
}

impl Pattern {
    /// Which of the three palette colours lies at (u, v). Coordinates outside [0, 1] are
    /// clamped.
    pub fn palette_index(&self, u: f64, v: f64) -> usize {
        let u = u.clamp(0.0, 1.0);
        let v = v.clamp(0.0, 1.0);
        match *self {
            Pattern::Checker { cells } => {
                let n = f64::from(cells.max(1));
                let (i, j) = ((u * n) as u32, (v * n) as u32);
                ((i + j) % 2) as usize
            }
            Pattern::Rings { count } => {
                let r = ((u - 0.5).hypot(v - 0.5) * 2.0).min(1.0);
                if r < 0.12 {
                    2
                } else {
                    ((r * f64::from(count.max(1))) as u32 % 2) as usize
                }
            }
            Pattern::Face => {
                let (x, y) = (u - 0.5, v - 0.5);
                let head = x * x / 0.16 + y * y / 0.2 < 1.0;
                if !head {
                    return 0;
                }
                // v grows downward on the poster: eyes above the centre, mouth below.
                let eye = |ex: f64| (x - ex).hypot(y + 0.12) < 0.07;
                let r = x.hypot(y + 0.02);
                let mouth = y > 0.08 && (0.2..0.26).contains(&r);
                if eye(-0.14) || eye(0.14) || mouth {
                    2
                } else {
                    1
                }
            }
            Pattern::Text { seed } => {
                if v < 0.16 {
                    return 1;
                }
                let margin = 0.08;
                if !(margin..1.0 - margin).contains(&u) || v > 0.94 {
                    return 0;
                }
                let line_f = (v - 0.16) / 0.78 * 9.0;
                let line = line_f as u32;
                if line_f.fract() > 0.55 {
                    return 0;
                }
                // Words: runs of ink separated by gaps, lengths from the hash.
                let mut x = margin;
                let mut word = 0;
                while x < 1.0 - margin {
                    let len = 0.05 + 0.15 * hash01(seed, line, word);
                    if u >= x && u < x + len {
                        return 2;
                    }
                    x += len + 0.035;
                    word += 1;
                }
                0
            }
            Pattern::Stripes { count } => {
                let s = (u + v) * f64::from(count.max(1));
                (s as u32 % 2) as usize
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn histogram(p: Pattern) -> [usize; 3] {
        let mut h = [0; 3];
        for i in 0..64 {
            for j in 0..64 {
                h[p.palette_index((f64::from(i) + 0.5) / 64.0, (f64::from(j) + 0.5) / 64.0)] += 1;
            }
        }
        h
    }

    #[test]
    fn patterns_use_the_palette_with_contrast() {
        // A checkerboard is half and half.
        assert_eq!(histogram(Pattern::Checker { cells: 4 }), [2048, 2048, 0]);
        for p in [
            Pattern::Rings { count: 6 },
            Pattern::Face,
            Pattern::Text { seed: 3 },
            Pattern::Stripes { count: 5 },
        ] {
            let h = histogram(p);
            // Every pattern mixes at least two colours in sizeable amounts.
            let used = h.iter().filter(|&&n| n > 64).count();
            assert!(used >= 2, "{p:?} has histogram {h:?}");
        }
        assert_eq!(Pattern::Face.palette_index(0.02, 0.02), 0);
        assert_eq!(Pattern::Face.palette_index(0.5, 0.5), 1);
        assert_eq!(Pattern::Rings { count: 6 }.palette_index(0.5, 0.5), 2);
    }
}
