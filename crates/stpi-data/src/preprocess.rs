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
    resize_with_pad_into(img, size, &mut out);
    out
}

/// [`resize_with_pad`] into `out` (`3·size·size` values, overwritten), so that the loader
/// writes each image straight into its place in the sample.
pub fn resize_with_pad_into(img: &RgbImage, size: u32, out: &mut [f32]) {
    let s = size as usize;
    assert_eq!(out.len(), 3 * s * s, "out holds one 3×size×size image");
    let (w, h) = (img.width as usize, img.height as usize);
    if w == s && h == s {
        // What the resample gives at scale 1, bit for bit (every tap lands on a pixel centre
        // with weight 0), without the taps: LeRobot datasets are often stored at 224².
        let (r, gb) = out.split_at_mut(s * s);
        let (g, b) = gb.split_at_mut(s * s);
        for (i, px) in img.data.chunks_exact(3).enumerate() {
            r[i] = f32::from(px[0]) / 255.0;
            g[i] = f32::from(px[1]) / 255.0;
            b[i] = f32::from(px[2]) / 255.0;
        }
        return;
    }
    out.fill(0.0);
    if w == 0 || h == 0 || s == 0 {
        return;
    }
    letterbox(img, s, out);
}

/// Source taps and weight of each of `n` output positions over `src` input pixels.
fn taps(n: usize, src: usize) -> Vec<(usize, usize, f32)> {
    (0..n)
        .map(|i| {
            let p = ((i as f32 + 0.5) * src as f32 / n as f32 - 0.5).clamp(0.0, (src - 1) as f32);
            let i0 = p.floor() as usize;
            (i0, (i0 + 1).min(src - 1), p - i0 as f32)
        })
        .collect()
}

/// The bilinear resample onto the centred `nw`×`nh` area of the zeroed `out`, separable: each
/// source row that a tap reads is interpolated across once (planar, [3][nw]), then output rows
/// blend two of those. Every value goes through the same operations as the 2×2 formula
/// `top + (bottom − top)·fy` with `top`, `bottom` interpolated across, so the result does not
/// depend on the order the work is done in.
fn letterbox(img: &RgbImage, s: usize, out: &mut [f32]) {
    let (w, h) = (img.width as usize, img.height as usize);
    let scale = s as f64 / w.max(h) as f64;
    let (nw, nh) = (
        ((w as f64 * scale).round() as usize).clamp(1, s),
        ((h as f64 * scale).round() as usize).clamp(1, s),
    );
    let (ox, oy) = ((s - nw) / 2, (s - nh) / 2);
    let (cols, rows) = (taps(nw, w), taps(nh, h));
    // Interpolated source rows, computed on first use: [h][3][nw].
    let mut across = vec![0.0f32; h * 3 * nw];
    let mut done = vec![false; h];
    let mut row = |y: usize, across: &mut [f32]| {
        if std::mem::replace(&mut done[y], true) {
            return;
        }
        let src = &img.data[y * w * 3..(y + 1) * w * 3];
        let dst = &mut across[y * 3 * nw..(y + 1) * 3 * nw];
        for (x, &(x0, x1, fx)) in cols.iter().enumerate() {
            for c in 0..3 {
                let (a, b) = (f32::from(src[x0 * 3 + c]), f32::from(src[x1 * 3 + c]));
                dst[c * nw + x] = a + (b - a) * fx;
            }
        }
    };
    for (y, &(y0, y1, fy)) in rows.iter().enumerate() {
        row(y0, &mut across);
        row(y1, &mut across);
        for c in 0..3 {
            let top = &across[(y0 * 3 + c) * nw..(y0 * 3 + c + 1) * nw];
            let bottom = &across[(y1 * 3 + c) * nw..(y1 * 3 + c + 1) * nw];
            let o = c * s * s + (oy + y) * s + ox;
            for ((dst, &t), &b) in out[o..o + nw].iter_mut().zip(top).zip(bottom) {
                *dst = (t + (b - t) * fy) / 255.0;
            }
        }
    }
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

    /// The 2×2 bilinear formula evaluated per output value, the definition the separable
    /// resample must reproduce bit for bit.
    fn per_pixel(img: &RgbImage, size: u32) -> Vec<f32> {
        let s = size as usize;
        let (w, h) = (img.width as usize, img.height as usize);
        let scale = s as f64 / w.max(h) as f64;
        let nw = ((w as f64 * scale).round() as usize).clamp(1, s);
        let nh = ((h as f64 * scale).round() as usize).clamp(1, s);
        let (ox, oy) = ((s - nw) / 2, (s - nh) / 2);
        let px = |x: usize, y: usize, c: usize| f32::from(img.data[(y * w + x) * 3 + c]);
        let mut out = vec![0.0f32; 3 * s * s];
        for (y, &(y0, y1, fy)) in taps(nh, h).iter().enumerate() {
            for (x, &(x0, x1, fx)) in taps(nw, w).iter().enumerate() {
                for c in 0..3 {
                    let top = px(x0, y0, c) + (px(x1, y0, c) - px(x0, y0, c)) * fx;
                    let bottom = px(x0, y1, c) + (px(x1, y1, c) - px(x0, y1, c)) * fx;
                    out[c * s * s + (oy + y) * s + ox + x] = (top + (bottom - top) * fy) / 255.0;
                }
            }
        }
        out
    }

    fn noise(width: u32, height: u32) -> RgbImage {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let data = (0..width * height * 3)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 56) as u8
            })
            .collect();
        RgbImage {
            width,
            height,
            data,
        }
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn the_separable_resample_is_the_per_pixel_formula_bit_for_bit() {
        // Downscaled (DROID's 320×180), upscaled, tall, and one pixel.
        for (w, h, size) in [(320, 180, 224), (64, 48, 224), (30, 70, 32), (1, 1, 4)] {
            let img = noise(w, h);
            assert_eq!(
                bits(&resize_with_pad(&img, size)),
                bits(&per_pixel(&img, size)),
                "{w}×{h} → {size}"
            );
        }
    }

    #[test]
    fn a_frame_of_the_target_size_passes_through_as_the_resample_would_give_it() {
        let img = noise(224, 224);
        let out = resize_with_pad(&img, 224);
        assert_eq!(bits(&out), bits(&per_pixel(&img, 224)));
        // Channel planes of the interleaved bytes, over 255.
        assert_eq!(out[224 * 224 + 5], f32::from(img.data[5 * 3 + 1]) / 255.0);
        // Into a dirty buffer: every value is overwritten, also where a resample pads.
        let mut dirty = vec![7.0f32; 3 * 224 * 224];
        resize_with_pad_into(&img, 224, &mut dirty);
        assert_eq!(bits(&dirty), bits(&out));
        let wide = noise(224, 100);
        resize_with_pad_into(&wide, 224, &mut dirty);
        assert_eq!(bits(&dirty), bits(&resize_with_pad(&wide, 224)));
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
