//! Actions of SPEC §3.9, built from an episode's end-effector poses rather than read from a
//! dataset's `action` column, whose meaning differs between sources (DROID's RLDS `action` is
//! ambiguous; LeRobot's DROID port stores joint positions there).

use crate::episode::Episode;
use crate::geometry::{mat3_mul, rotation_vector, transpose3};

/// Real action dimensions: Δx (3), Δθ (3), g (1), Δt (1).
pub const ACTION_REAL_DIM: usize = 8;

/// The action taking frame `i` to frame `i + 1`, or `None` at the episode's last frame:
/// [Δx = p_{i+1} − p_i, Δθ = rotvec(R_{i+1} R_iᵀ), g = gripper_{i+1}, Δt = t_{i+1} − t_i].
/// Δθ is left-multiplied, so it is expressed in the base frame like Δx.
pub fn action_at(episode: &Episode, i: usize) -> Option<[f64; ACTION_REAL_DIM]> {
    let (now, next) = (episode.ee_poses.get(i)?, episode.ee_poses.get(i + 1)?);
    let rot = rotation_vector(&mat3_mul(&next.rotation, &transpose3(&now.rotation)));
    Some([
        next.position[0] - now.position[0],
        next.position[1] - now.position[1],
        next.position[2] - now.position[2],
        rot[0],
        rot[1],
        rot[2],
        *episode.gripper.get(i + 1)?,
        episode.timestamps.get(i + 1)? - episode.timestamps.get(i)?,
    ])
}

/// An H-step chunk starting at frame `t`, zero-padded to `action_dim` columns.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ActionChunk {
    /// [horizon, action_dim], row-major.
    pub values: Vec<f32>,
    /// [horizon]: false past the end of the current sub-task or of the episode.
    pub step_mask: Vec<bool>,
    /// [action_dim]: true for the 8 real dimensions.
    pub dim_mask: Vec<bool>,
}

impl ActionChunk {
    /// All steps masked, for samples without actions (ScanNet).
    pub fn empty(horizon: usize, action_dim: usize) -> Self {
        ActionChunk {
            values: vec![0.0; horizon * action_dim],
            step_mask: vec![false; horizon],
            dim_mask: (0..action_dim).map(|d| d < ACTION_REAL_DIM).collect(),
        }
    }

    /// Steps t … t+H−1, each valid while it starts before `end` (the current sub-task's
    /// exclusive end frame) and the episode has a next frame. The last valid step is the one
    /// that reaches the sub-task's end frame: that move completes the sub-task.
    pub fn build(
        episode: &Episode,
        t: usize,
        end: usize,
        horizon: usize,
        action_dim: usize,
    ) -> Self {
        let mut chunk = Self::empty(horizon, action_dim);
        for h in 0..horizon {
            let i = t + h;
            if i >= end {
                break;
            }
            let Some(a) = action_at(episode, i) else {
                break;
            };
            let row = &mut chunk.values[h * action_dim..h * action_dim + ACTION_REAL_DIM];
            for (dst, src) in row.iter_mut().zip(a) {
                *dst = src as f32;
            }
            chunk.step_mask[h] = true;
        }
        chunk
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::tests::straight_line_episode;
    use crate::geometry::rotation_from_extrinsic_xyz;

    #[test]
    fn action_of_a_straight_yawing_move() {
        let ep = straight_line_episode();
        let a = action_at(&ep, 2).unwrap();
        // 1 cm along x, 0.1 rad about z, gripper 3/9, 0.1 s — the episode's construction.
        let want = [0.01, 0.0, 0.0, 0.0, 0.0, 0.1, 3.0 / 9.0, 0.1];
        for (got, want) in a.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{a:?}");
        }
        assert!(action_at(&ep, 9).is_none());
    }

    #[test]
    fn delta_rotation_is_in_the_base_frame() {
        // From yaw 90° to yaw 90° + roll 90° (extrinsic roll is applied first, about base x,
        // then yaw): R1 R0ᵀ = Rz(90°) Rx(90°) Rz(90°)ᵀ, a 90° turn about Rz(90°)·x̂ = ŷ.
        let mut ep = straight_line_episode();
        let h = std::f64::consts::FRAC_PI_2;
        ep.ee_poses[0].rotation = rotation_from_extrinsic_xyz(0.0, 0.0, h);
        ep.ee_poses[1].rotation = rotation_from_extrinsic_xyz(h, 0.0, h);
        let a = action_at(&ep, 0).unwrap();
        for (got, want) in a[3..6].iter().zip([0.0, h, 0.0]) {
            assert!((got - want).abs() < 1e-12, "{:?}", &a[3..6]);
        }
    }

    #[test]
    fn chunk_stops_at_the_sub_task_end_and_pads_dims() {
        let ep = straight_line_episode();
        let c = ActionChunk::build(&ep, 4, 7, 5, 32);
        assert_eq!(c.step_mask, [true, true, true, false, false]);
        assert_eq!(c.dim_mask.iter().filter(|m| **m).count(), 8);
        assert_eq!(c.values.len(), 5 * 32);
        assert!((c.values[0] - 0.01).abs() < 1e-7);
        assert!(
            (c.values[2 * 32 + 6] - 7.0 / 9.0).abs() < 1e-7,
            "g at frame 7"
        );
        assert!(c.values[3 * 32..].iter().all(|v| *v == 0.0));
        assert!(c.values[8..32].iter().all(|v| *v == 0.0));
        // The episode's last frame has no next pose: the chunk ends there too.
        assert_eq!(
            ActionChunk::build(&ep, 8, 10, 3, 8).step_mask,
            [true, false, false]
        );
    }
}
