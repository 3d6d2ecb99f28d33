//! Image preprocessing of SPEC §3.2: aspect-preserving resize with padding to a square (224),
//! then each encoder's normalisation. The loader hands out [0, 1] pixels once; SigLIP and
//! DINOv2 each normalise their own copy, since they want different inputs.

use crate::image_io::RgbImage;

pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Resizes (bilinear, pixel centres aligned) so the longer side is `size`, centres the result
/// on a black `size`×`size` canvas, and returns CHW floats in [0, 1] (`3·size·size` values).
pub fn resize_with_pad(img: &RgbImage, size: u32) -> Vec<f32> {
    let s = size as usize;
    let mut out = vec![0.0f32; 3 * s * s];
    let (w, h) = (img.width as usize, img.height as usize);
    if w == 0 || h == 0 || s == 0 {
        return out;
    }
    let scale = s as f64 / w.max(h) as f64;
    let (nw, nh) = (
        ((w as f64 * scale).round() as usize).clamp(1, s),
        ((h as f64 * scale).round() as usize).clamp(1, s),
    );
    let (ox, oy) = ((s - nw) / 2, (s - nh) / 2);
    // Source taps and weights per output column, computed once: this is the loader's hot loop.
    let taps = |n: usize, src: usize| -> Vec<(usize, usize, f32)> {
        (0..n)
            .map(|i| {
                let p =
                    ((i as f32 + 0.5) * src as f32 / n as f32 - 0.5).clamp(0.0, (src - 1) as f32);
                let i0 = p.floor() as usize;
                (i0, (i0 + 1).min(src - 1), p - i0 as f32)
            })
            .collect()
    };
    let (cols, rows) = (taps(nw, w), taps(nh, h));
    let px = |x: usize, y: usize, c: usize| f32::from(img.data[(y * w + x) * 3 + c]);
    for (y, &(y0, y1, fy)) in rows.iter().enumerate() {
        for (x, &(x0, x1, fx)) in cols.iter().enumerate() {
            for c in 0..3 {
                let top = px(x0, y0, c) + (px(x1, y0, c) - px(x0, y0, c)) * fx;
                let bottom = px(x0, y1, c) + (px(x1, y1, c) - px(x0, y1, c)) * fx;
                out[c * s * s + (oy + y) * s + ox + x] = (top + (bottom - top) * fy) / 255.0;
            }
        }
    }
    out
}

/// SigLIP input: [0, 1] → [−1, 1].
pub fn siglip_normalize(chw: &mut [f32]) {
    for v in chw {
        *v = *v * 2.0 - 1.0;
    }
}

/// DINOv2 input: ImageNet mean/std per channel of a CHW image.
pub fn dinov2_normalize(chw: &mut [f32]) {
    let plane = chw.len() / 3;
    for (c, channel) in chw.chunks_mut(plane.max(1)).enumerate().take(3) {
        for v in channel {
            *v = (*v - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wide_image_is_letterboxed() {
        // 4×2 white image into 4×4: rows 1..3 white, rows 0 and 3 black padding.
        let img = RgbImage {
            width: 4,
            height: 2,
            data: vec![255; 4 * 2 * 3],
        };
        let out = resize_with_pad(&img, 4);
        let row = |c: usize, y: usize| &out[c * 16 + y * 4..c * 16 + y * 4 + 4];
        assert_eq!(row(0, 0), [0.0; 4]);
        assert_eq!(row(1, 1), [1.0; 4]);
        assert_eq!(row(2, 2), [1.0; 4]);
        assert_eq!(row(0, 3), [0.0; 4]);
    }

    #[test]
    fn normalisations() {
        let mut x = vec![0.0, 0.5, 1.0];
        siglip_normalize(&mut x);
        assert_eq!(x, [-1.0, 0.0, 1.0]);
        let mut y = vec![0.485, 0.456, 0.406];
        dinov2_normalize(&mut y);
        assert!(y.iter().all(|v| v.abs() < 1e-6));
    }
}
