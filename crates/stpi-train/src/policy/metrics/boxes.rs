//! Boxes: L1 over the valid values (a point target has no size), centre L1, and the 3D IoU of
//! the axis-aligned boxes where the target has a size (a negative predicted size counts as 0).

use serde::Serialize;

use super::Mean;

#[derive(Clone, Debug, Serialize)]
pub struct SpatialMetrics {
    /// Valid box values (centre and, where known, size).
    pub values: u64,
    /// Mean |pred − target| over the valid values, metres.
    pub l1_m: Option<f64>,
    /// The same over the centre values only.
    pub center_l1_m: Option<f64>,
    /// Targets with a size, the ones IoU is measured on.
    pub boxes: u64,
    pub iou_3d: Option<f64>,
}

/// Running means over every valid box value and every sized target box of the set.
#[derive(Default)]
pub struct BoxSums {
    value_l1: Mean,
    centre_l1: Mean,
    iou: Mean,
}

impl BoxSums {
    /// One prompt's box, `[cx, cy, cz, sx, sy, sz]` predicted and target, with the target's
    /// mask of valid values.
    pub fn add(&mut self, predicted: &[f32], target: &[f32], valid: &[bool]) {
        for d in (0..6).filter(|&d| valid[d]) {
            let error = f64::from((predicted[d] - target[d]).abs());
            self.value_l1.add(error);
            if d < 3 {
                self.centre_l1.add(error);
            }
        }
        if valid.iter().all(|&v| v) {
            self.iou.add(iou_3d(predicted, target));
        }
    }

    pub fn finish(&self) -> SpatialMetrics {
        SpatialMetrics {
            values: self.value_l1.count,
            l1_m: self.value_l1.mean(),
            center_l1_m: self.centre_l1.mean(),
            boxes: self.iou.count,
            iou_3d: self.iou.mean(),
        }
    }
}

/// IoU of two axis-aligned boxes given as [cx, cy, cz, sx, sy, sz]; a negative size is an
/// empty box.
pub fn iou_3d(a: &[f32], b: &[f32]) -> f64 {
    let mut inter = 1.0;
    let (mut va, mut vb) = (1.0, 1.0);
    for d in 0..3 {
        let (sa, sb) = (f64::from(a[d + 3]).max(0.0), f64::from(b[d + 3]).max(0.0));
        let (ca, cb) = (f64::from(a[d]), f64::from(b[d]));
        let lo = (ca - sa / 2.0).max(cb - sb / 2.0);
        let hi = (ca + sa / 2.0).min(cb + sb / 2.0);
        inter *= (hi - lo).max(0.0);
        va *= sa;
        vb *= sb;
    }
    let union = va + vb - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_of_boxes_by_hand() {
        let unit = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        assert_eq!(iou_3d(&unit, &unit), 1.0);
        // Shifted by half a side along x: overlap 0.5, union 1.5.
        let shifted = [0.5, 0.0, 0.0, 1.0, 1.0, 1.0];
        assert!((iou_3d(&unit, &shifted) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(iou_3d(&unit, &[3.0, 0.0, 0.0, 1.0, 1.0, 1.0]), 0.0);
        assert_eq!(iou_3d(&unit, &[0.0, 0.0, 0.0, -1.0, 1.0, 1.0]), 0.0);
    }

    /// Prompt A: a sized unit box, predicted shifted by 0.5 m along x and 0.5 m too wide in y
    /// (errors 0.5, 0, 0 | 0, 0.5, 0): IoU = overlap 0.5·1·1 / union (1 + 1.5 − 0.5) = 0.25.
    /// Prompt B: a point target (centre only), predicted 0.25 m off in z (errors 0, 0, 0.25);
    /// its predicted size is ignored and it has no IoU.
    ///
    /// values 6 + 3 = 9, L1 = (0.5 + 0.5 + 0.25) / 9 = 1.25 / 9;
    /// centre L1 = (0.5 + 0.25) / 6 = 0.125; boxes 1, IoU 0.25.
    #[test]
    fn l1_centre_l1_and_iou_by_hand() {
        let mut sums = BoxSums::default();
        sums.add(
            &[0.5, 0.0, 0.0, 1.0, 1.5, 1.0],
            &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0],
            &[true; 6],
        );
        sums.add(
            &[1.0, 2.0, 3.25, 9.0, 9.0, 9.0],
            &[1.0, 2.0, 3.0, 0.0, 0.0, 0.0],
            &[true, true, true, false, false, false],
        );
        let m = sums.finish();
        assert_eq!((m.values, m.boxes), (9, 1));
        assert!((m.l1_m.unwrap() - 1.25 / 9.0).abs() < 1e-12);
        assert!((m.center_l1_m.unwrap() - 0.125).abs() < 1e-12);
        assert!((m.iou_3d.unwrap() - 0.25).abs() < 1e-12);
    }
}
