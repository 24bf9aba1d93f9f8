//! Fixed MANO index tables (manopth / smplx conventions, spec §8).

use flowhoi_hoi_repr::Hand;

/// Skeleton joints of MANO (wrist plus 15 finger joints).
pub const SKELETON_JOINTS: usize = 16;
/// Joints with the five fingertips appended.
pub const JOINTS_WITH_TIPS: usize = 21;

/// Fingertip vertices (thumb, index, middle, ring, pinky) of the right hand.
pub const RIGHT_TIP_VERTICES: [usize; 5] = [745, 317, 444, 556, 673];
/// Fingertip vertices of the left hand: the middle tip is vertex 445.
pub const LEFT_TIP_VERTICES: [usize; 5] = [745, 317, 445, 556, 673];

/// The fingertip vertices of `hand`.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::Hand;
/// use flowhoi_mano::joints::tip_vertices;
/// assert_eq!(tip_vertices(Hand::Right)[2], 444);
/// assert_eq!(tip_vertices(Hand::Left)[2], 445);
/// ```
pub fn tip_vertices(hand: Hand) -> [usize; 5] {
    match hand {
        Hand::Left => LEFT_TIP_VERTICES,
        Hand::Right => RIGHT_TIP_VERTICES,
    }
}

/// `openpose[i] = mano_with_tips[OPENPOSE_FROM_MANO[i]]`: reorders the 16 MANO joints plus the 5
/// tips (indices 16..21) into the OpenPose / manopth order (wrist, then each finger from root to
/// tip: thumb, index, middle, ring, pinky).
///
/// # Example
/// ```
/// use flowhoi_mano::joints::OPENPOSE_FROM_MANO;
/// // OpenPose 1..=4 is the thumb: MANO joints 13, 14, 15, then the thumb tip (16).
/// assert_eq!(&OPENPOSE_FROM_MANO[1..5], &[13, 14, 15, 16]);
/// ```
pub const OPENPOSE_FROM_MANO: [usize; JOINTS_WITH_TIPS] = [
    0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20,
];

/// The 16 boundary vertices of MANO's wrist opening, in ring order. A barycentre vertex over
/// them plus 16 triangles closes the mesh (for volume-based metrics).
///
/// # Example
/// ```
/// assert_eq!(flowhoi_mano::joints::WRIST_RING.len(), 16);
/// ```
pub const WRIST_RING: [usize; 16] = [
    78, 121, 214, 215, 279, 239, 234, 92, 38, 122, 118, 117, 119, 120, 108, 79,
];

/// The distal joint of each finger, thumb first (thumb, index, middle, ring, pinky), MANO order.
pub const DISTAL_JOINTS: [usize; 5] = [15, 3, 6, 12, 9];

impl crate::model::HandModel {
    /// The fingerpad vertices of each finger (thumb first): the vertices whose largest skinning
    /// weight is on the finger's distal joint ([`DISTAL_JOINTS`]). Model-independent, so
    /// official MANO and the embedded hand both work.
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{embedded::embedded_hand, joints::tip_vertices};
    /// use flowhoi_hoi_repr::Hand;
    /// let hand = embedded_hand(Hand::Right);
    /// let pads = hand.fingerpad_vertices();
    /// let tips = tip_vertices(Hand::Right);
    /// for f in 0..5 {
    ///     assert!(pads[f].contains(&tips[f]));
    /// }
    /// ```
    pub fn fingerpad_vertices(&self) -> [Vec<usize>; 5] {
        let mut out: [Vec<usize>; 5] = Default::default();
        for (v, row) in self.weights.chunks_exact(SKELETON_JOINTS).enumerate() {
            let (j, _) = row
                .iter()
                .enumerate()
                .fold((0, f32::MIN), |b, (j, &x)| if x > b.1 { (j, x) } else { b });
            if let Some(f) = DISTAL_JOINTS.iter().position(|&d| d == j) {
                out[f].push(v);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn openpose_order_is_a_permutation_ending_fingers_at_tips() {
        let mut seen = [false; JOINTS_WITH_TIPS];
        for &j in &OPENPOSE_FROM_MANO {
            assert!(!seen[j]);
            seen[j] = true;
        }
        // Each finger's fourth entry (OpenPose 4, 8, 12, 16, 20) is a tip (MANO index ≥ 16).
        for finger in 0..5 {
            assert_eq!(OPENPOSE_FROM_MANO[4 * finger + 4], 16 + finger);
        }
    }

    #[test]
    fn wrist_ring_has_distinct_vertices() {
        let mut v = WRIST_RING.to_vec();
        v.sort_unstable();
        v.dedup();
        assert_eq!(v.len(), 16);
    }
}
