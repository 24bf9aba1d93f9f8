//! The Allegro hand (right and left), embedded from `assets/allegro/` (dex-urdf's URDFs; see
//! `assets/allegro/NOTICE.md` for provenance and the BSD-2 / MIT licenses).
//!
//! Keypoint mapping (OpenPose order → link). On the right hand joints 0–3 are the index finger
//! (+y), 4–7 the middle, 8–11 the ring and 12–15 the thumb. The **left** URDF mirrors the thumb
//! to −y, so there chain 8–11 sits next to the thumb and is the index finger, and chain 0–3 is
//! the ring finger. Joints are always addressed by name.
//!
//! | keypoints | right | left |
//! |---|---|---|
//! | 0 wrist | `wrist` | `wrist` |
//! | 1–4 thumb | `link_13.0`, `link_14.0`, `link_15.0`, `link_15.0_tip` | same |
//! | 5–8 index | `link_1.0` … `link_3.0_tip` | `link_9.0` … `link_11.0_tip` |
//! | 9–12 middle | `link_5.0` … `link_7.0_tip` | same |
//! | 13–16 ring | `link_9.0` … `link_11.0_tip` | `link_1.0` … `link_3.0_tip` |
//! | 17–20 pinky | — | — |

use std::path::PathBuf;

use flowhoi_hoi_repr::Hand;

use crate::error::Result;
use crate::hand::RobotHand;
use crate::tree::KinematicTree;

/// The right-hand URDF text.
pub const RIGHT_URDF: &str = include_str!("../assets/allegro/allegro_hand_right.urdf");
/// The left-hand URDF text.
pub const LEFT_URDF: &str = include_str!("../assets/allegro/allegro_hand_left.urdf");

/// Folder of the bundled meshes (where the URDFs' relative mesh paths resolve).
pub fn asset_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/allegro")
}

fn chain(first: usize) -> [String; 4] {
    [
        format!("link_{}.0", first + 1),
        format!("link_{}.0", first + 2),
        format!("link_{}.0", first + 3),
        format!("link_{}.0_tip", first + 3),
    ]
}

/// The default `(keypoint, link)` mapping of `side` (table above).
pub fn mapping(side: Hand) -> Vec<(usize, String)> {
    let (index, ring) = match side {
        Hand::Right => (0, 8),
        Hand::Left => (8, 0),
    };
    let mut m = vec![
        (0, "wrist".to_string()),
        (1, "link_13.0".to_string()),
        (2, "link_14.0".to_string()),
        (3, "link_15.0".to_string()),
        (4, "link_15.0_tip".to_string()),
    ];
    for (finger, first) in [(1usize, index), (2, 4), (3, ring)] {
        for (j, name) in chain(first).into_iter().enumerate() {
            m.push((4 * finger + 1 + j, name));
        }
    }
    m
}

/// The Allegro kinematic tree of `side`, with mesh paths resolving into [`asset_dir`].
pub fn tree(side: Hand) -> Result<KinematicTree> {
    let text = match side {
        Hand::Right => RIGHT_URDF,
        Hand::Left => LEFT_URDF,
    };
    KinematicTree::from_urdf_str(text, Some(&asset_dir()))
}

/// The Allegro hand of `side` with the default keypoint mapping.
pub fn hand(side: Hand) -> Result<RobotHand> {
    let m = mapping(side);
    let pairs: Vec<(usize, &str)> = m.iter().map(|(k, n)| (*k, n.as_str())).collect();
    RobotHand::new(tree(side)?, &pairs)
}

/// The right Allegro hand.
pub fn right() -> Result<RobotHand> {
    hand(Hand::Right)
}

/// The left Allegro hand.
pub fn left() -> Result<RobotHand> {
    hand(Hand::Left)
}
