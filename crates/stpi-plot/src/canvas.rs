//! An RGB drawing surface: pixels, filled rectangles, one-pixel lines and text in the
//! [`font`](crate::font). Drawing clips at the canvas edges, so layouts need not be exact.

use crate::Image;
use crate::font::{ADVANCE, GLYPH_W, glyph};

/// An RGB canvas; drawing clips at its edges.
pub struct Canvas {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl Canvas {
    pub fn new(width: usize, height: usize, background: [u8; 3]) -> Self {
        Canvas {
            width,
            height,
            data: background.repeat(width * height),
        }
    }

    pub fn put(&mut self, x: usize, y: usize, rgb: [u8; 3]) {
        if x < self.width && y < self.height {
            let o = (y * self.width + x) * 3;
            self.data[o..o + 3].copy_from_slice(&rgb);
        }
    }

    /// Draws `text` on one line with its top-left corner at (x, y).
    pub fn text(&mut self, x: usize, y: usize, text: &str, rgb: [u8; 3]) {
        for (i, c) in text.chars().enumerate() {
            for (row, bits) in glyph(c).iter().enumerate() {
                for col in 0..GLYPH_W {
                    if bits & (0b10000 >> col) != 0 {
                        self.put(x + i * ADVANCE + col, y + row, rgb);
                    }
                }
            }
        }
    }

    /// Fills the `w`×`h` rectangle whose top-left corner is (x, y).
    pub fn fill(&mut self, x: usize, y: usize, w: usize, h: usize, rgb: [u8; 3]) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(xx, yy, rgb);
            }
        }
    }

    /// A one-pixel line from `a` to `b`, both ends included (Bresenham, all octants). The walk
    /// visits every step between the ends, so callers keep them near the canvas.
    pub fn line(&mut self, a: (usize, usize), b: (usize, usize), rgb: [u8; 3]) {
        let (x1, y1) = (b.0 as i64, b.1 as i64);
        let (mut x, mut y) = (a.0 as i64, a.1 as i64);
        let dx = (x1 - x).abs();
        let dy = -(y1 - y).abs();
        let sx = if x < x1 { 1 } else { -1 };
        let sy = if y < y1 { 1 } else { -1 };
        let mut err = dx + dy;
        loop {
            // x and y stay between the two ends, so they are never negative.
            self.put(x as usize, y as usize, rgb);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    pub fn into_image(self) -> Image {
        Image {
            width: self.width as u32,
            height: self.height as u32,
            data: self.data,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::font::text_width;

    const INK: [u8; 3] = [255, 255, 255];
    const PAPER: [u8; 3] = [32, 32, 32];

    fn at(c: &Canvas, x: usize, y: usize) -> [u8; 3] {
        let o = (y * c.width + x) * 3;
        [c.data[o], c.data[o + 1], c.data[o + 2]]
    }

    #[test]
    fn text_is_drawn_in_the_given_colour() {
        let mut c = Canvas::new(20, 10, PAPER);
        c.text(1, 1, "I", INK);
        // 'I' starts with ".###.": its top row covers x = 2..=4 at y = 1.
        assert_eq!(at(&c, 2, 1), INK);
        assert_eq!(at(&c, 1, 1), PAPER);
        // Clipped, not a panic.
        c.text(18, 8, "WW", INK);
        assert_eq!(text_width("WW"), 11);
    }

    #[test]
    fn lines_join_their_ends_without_gaps() {
        for (a, b) in [
            ((0, 0), (9, 3)),
            ((9, 9), (2, 0)),
            ((4, 0), (4, 9)),
            ((0, 5), (9, 5)),
        ] {
            let mut c = Canvas::new(10, 10, PAPER);
            c.line(a, b, INK);
            assert_eq!(at(&c, a.0, a.1), INK);
            assert_eq!(at(&c, b.0, b.1), INK);
            // One pixel per step along the major axis: 8-connected, no holes.
            let (lo, hi, steep) = if a.0.abs_diff(b.0) >= a.1.abs_diff(b.1) {
                (a.0.min(b.0), a.0.max(b.0), false)
            } else {
                (a.1.min(b.1), a.1.max(b.1), true)
            };
            for i in lo..=hi {
                let inked = (0..10).any(|j| {
                    let (x, y) = if steep { (j, i) } else { (i, j) };
                    at(&c, x, y) == INK
                });
                assert!(inked, "{a:?}->{b:?} misses {i}");
            }
        }
    }
}
