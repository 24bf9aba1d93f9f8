//! Frame layouts as data: which slots of a feature vector hold what (spec §1.1–§1.3, paper
//! Sec. IV-A).
//!
//! A layout is a list of named [`FieldSpan`]s. Code asks a layout for a field's range instead of
//! writing `66..87`, so the GRAB, HOT3D and grasp variants share one implementation and an index
//! typo cannot creep in.

use std::ops::Range;

use crate::error::{Error, Result};

/// Joints per hand in the per-joint distance features (MANO 21-joint, OpenPose order).
pub const JOINTS_PER_HAND: usize = 21;
/// Floats of a 3D position.
pub const POSITION_DIM: usize = 3;
/// Floats of a 6D rotation.
pub const ORIENTATION_DIM: usize = 6;
/// PCA slots per hand in the released 117-D layout.
pub const PCA_SLOTS: usize = 24;
/// Width of the released interaction frame.
pub const INTERACTION_DIM: usize = 117;
/// Width of the released grasp frame (the hand part, dims `0..108`).
pub const GRASP_DIM: usize = 108;

/// Which hand.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::Hand;
/// assert_eq!(Hand::BOTH.map(Hand::name), ["left", "right"]);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Hand {
    /// The left hand.
    Left,
    /// The right hand.
    Right,
}

impl Hand {
    /// Both hands, left first (the order of the 117-D layout).
    pub const BOTH: [Hand; 2] = [Hand::Left, Hand::Right];

    /// `"left"` or `"right"`.
    pub fn name(self) -> &'static str {
        match self {
            Hand::Left => "left",
            Hand::Right => "right",
        }
    }
}

/// A named group of slots in a frame.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{Field, FrameLayout, Hand};
/// let f = Field::Orientation(Hand::Left);
/// assert_eq!(f.name(), "global_orient_l");
/// assert_eq!(FrameLayout::GRAB_117.range(f), Some(30..36));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Field {
    /// Wrist (MANO root joint) position in metres, 3 floats. The paper's `p̃ʰ`.
    WristPosition(Hand),
    /// MANO hand pose as PCA coefficients (24 for GRAB, 15 for HOT3D). The paper's `θʰ`.
    PosePca(Hand),
    /// MANO global orientation, 6D (first two rows of the matrix). The paper's `rʰ`.
    Orientation(Hand),
    /// Per-joint signed hand–object distances, 21 floats. The paper's `sʰ`.
    JointDistances(Hand),
    /// Object translation in metres, 3 floats. The paper's `pᵒ`.
    ObjectTranslation,
    /// Object rotation, 6D. The paper's `rᵒ`.
    ObjectRotation,
}

impl Field {
    /// A stable snake-case name, e.g. `"pca_left"`, matching the spec's slice names.
    pub fn name(self) -> &'static str {
        match self {
            Field::WristPosition(Hand::Left) => "pos_left",
            Field::WristPosition(Hand::Right) => "pos_right",
            Field::PosePca(Hand::Left) => "pca_left",
            Field::PosePca(Hand::Right) => "pca_right",
            Field::Orientation(Hand::Left) => "global_orient_l",
            Field::Orientation(Hand::Right) => "global_orient_r",
            Field::JointDistances(Hand::Left) => "sdf_left",
            Field::JointDistances(Hand::Right) => "sdf_right",
            Field::ObjectTranslation => "object_translation",
            Field::ObjectRotation => "object_rotation",
        }
    }
}

/// Where a field lives in a frame: `start..start + len`.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{Field, FrameLayout};
/// let s = FrameLayout::GRAB_117.span(Field::ObjectRotation).unwrap();
/// assert_eq!(s.range(), 111..117);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldSpan {
    /// The field.
    pub field: Field,
    /// First slot.
    pub start: usize,
    /// Number of slots.
    pub len: usize,
}

impl FieldSpan {
    /// The slot range.
    pub fn range(&self) -> Range<usize> {
        self.start..self.start + self.len
    }
}

const fn span(field: Field, start: usize, len: usize) -> FieldSpan {
    FieldSpan { field, start, len }
}

const GRAB_SPANS: [FieldSpan; 10] = [
    span(Field::WristPosition(Hand::Left), 0, 3),
    span(Field::WristPosition(Hand::Right), 3, 3),
    span(Field::PosePca(Hand::Left), 6, 24),
    span(Field::Orientation(Hand::Left), 30, 6),
    span(Field::PosePca(Hand::Right), 36, 24),
    span(Field::Orientation(Hand::Right), 60, 6),
    span(Field::JointDistances(Hand::Left), 66, 21),
    span(Field::JointDistances(Hand::Right), 87, 21),
    span(Field::ObjectTranslation, 108, 3),
    span(Field::ObjectRotation, 111, 6),
];

const HOT3D_SPANS: [FieldSpan; 10] = [
    span(Field::WristPosition(Hand::Left), 0, 3),
    span(Field::WristPosition(Hand::Right), 3, 3),
    span(Field::PosePca(Hand::Left), 6, 15),
    span(Field::Orientation(Hand::Left), 30, 6),
    span(Field::PosePca(Hand::Right), 36, 15),
    span(Field::Orientation(Hand::Right), 60, 6),
    span(Field::JointDistances(Hand::Left), 66, 21),
    span(Field::JointDistances(Hand::Right), 87, 21),
    span(Field::ObjectTranslation, 108, 3),
    span(Field::ObjectRotation, 111, 6),
];

/// How MANO interprets the PCA coefficients of a layout (spec §8).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{FrameLayout, layout::ManoConvention};
/// assert_eq!(FrameLayout::HOT3D_117.mano_convention(), ManoConvention::Hot3d);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ManoConvention {
    /// GRAB: `flat_hand_mean = true`, 24 PCA components.
    Grab,
    /// HOT3D: `flat_hand_mean = false`, 15 PCA components.
    Hot3d,
}

/// A frame layout: width, PCA count and the spans of its fields.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::layout::{Field, FrameLayout, Hand};
/// let l = FrameLayout::by_name("grab117")?;
/// assert_eq!(l.dim(), 117);
/// assert_eq!(l.range(Field::JointDistances(Hand::Right)), Some(87..108));
/// assert_eq!(FrameLayout::GRASP_108.range(Field::ObjectTranslation), None);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLayout {
    name: &'static str,
    dim: usize,
    mano: ManoConvention,
    spans: &'static [FieldSpan],
}

impl FrameLayout {
    /// The released GRAB interaction layout, 117-D with 24 PCA coefficients (spec §1.1).
    pub const GRAB_117: FrameLayout = FrameLayout {
        name: "grab117",
        dim: INTERACTION_DIM,
        mano: ManoConvention::Grab,
        spans: &GRAB_SPANS,
    };

    /// The HOT3D interaction layout: same 117 slots, only 15 PCA coefficients read per hand
    /// (left `6..21`, right `36..51`; slots `21..30`, `51..60` unused), spec §1.2.
    pub const HOT3D_117: FrameLayout = FrameLayout {
        name: "hot3d117",
        dim: INTERACTION_DIM,
        mano: ManoConvention::Hot3d,
        spans: &HOT3D_SPANS,
    };

    /// The grasp (stage-1) layout: dims `0..108` of the GRAB layout, no object pose (spec §1.3).
    pub const GRASP_108: FrameLayout = FrameLayout {
        name: "grasp108",
        dim: GRASP_DIM,
        mano: ManoConvention::Grab,
        spans: GRAB_SPANS.split_at(8).0,
    };

    /// The grasp layout of HOT3D-trained models: dims `0..108` with 15 PCA coefficients.
    pub const HOT3D_GRASP_108: FrameLayout = FrameLayout {
        name: "hot3d_grasp108",
        dim: GRASP_DIM,
        mano: ManoConvention::Hot3d,
        spans: HOT3D_SPANS.split_at(8).0,
    };

    /// Every known layout.
    pub const ALL: [&'static FrameLayout; 4] = [
        &FrameLayout::GRAB_117,
        &FrameLayout::HOT3D_117,
        &FrameLayout::GRASP_108,
        &FrameLayout::HOT3D_GRASP_108,
    ];

    /// Looks a layout up by its name (`grab117`, `hot3d117`, `grasp108`, `hot3d_grasp108`).
    ///
    /// # Errors
    /// [`Error::UnknownLayout`] for any other name; the message lists the known ones.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::layout::FrameLayout;
    /// assert_eq!(FrameLayout::by_name("hot3d117")?.pca_len(), 15);
    /// assert!(FrameLayout::by_name("grab118").is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn by_name(name: &str) -> Result<&'static FrameLayout> {
        FrameLayout::ALL
            .iter()
            .copied()
            .find(|l| l.name == name)
            .ok_or_else(|| Error::UnknownLayout {
                name: name.to_string(),
                known: FrameLayout::ALL
                    .iter()
                    .map(|l| l.name)
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// The layout's name.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// Floats per frame.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// PCA coefficients per hand that this layout's MANO convention reads.
    pub fn pca_len(&self) -> usize {
        self.span(Field::PosePca(Hand::Left)).map_or(0, |s| s.len)
    }

    /// The MANO convention of the PCA slots.
    pub fn mano_convention(&self) -> ManoConvention {
        self.mano
    }

    /// All field spans, in slot order.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::FrameLayout;
    /// let total: usize = FrameLayout::GRAB_117.spans().iter().map(|s| s.len).sum();
    /// assert_eq!(total, 117);
    /// ```
    pub fn spans(&self) -> &'static [FieldSpan] {
        self.spans
    }

    /// The span of `field`, or `None` if this layout lacks it.
    pub fn span(&self, field: Field) -> Option<FieldSpan> {
        self.spans.iter().copied().find(|s| s.field == field)
    }

    /// The slot range of `field`, or `None` if this layout lacks it.
    pub fn range(&self, field: Field) -> Option<Range<usize>> {
        self.span(field).map(|s| s.range())
    }

    /// Whether the layout carries an object pose.
    pub fn has_object(&self) -> bool {
        self.span(Field::ObjectTranslation).is_some()
    }

    /// The range of `field`, or a [`Error::MissingField`] naming `operation`.
    pub(crate) fn require(&self, field: Field, operation: &'static str) -> Result<Range<usize>> {
        self.range(field).ok_or(Error::MissingField {
            layout: self.name,
            field: field.name(),
            operation,
        })
    }

    /// The grasp layout that is this layout's hand part (`0..108`), or `self` if it has no object.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::FrameLayout;
    /// assert_eq!(FrameLayout::GRAB_117.grasp_part(), &FrameLayout::GRASP_108);
    /// assert_eq!(FrameLayout::GRAB_117.grasp_part().dim(), 108);
    /// ```
    pub fn grasp_part(&self) -> &'static FrameLayout {
        match self.mano {
            ManoConvention::Grab => &FrameLayout::GRASP_108,
            ManoConvention::Hot3d => &FrameLayout::HOT3D_GRASP_108,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn released_grab_layout_matches_spec_table() {
        // spec §1.1, row by row.
        let l = FrameLayout::GRAB_117;
        let expect = [
            ("pos_left", 0..3),
            ("pos_right", 3..6),
            ("pca_left", 6..30),
            ("global_orient_l", 30..36),
            ("pca_right", 36..60),
            ("global_orient_r", 60..66),
            ("sdf_left", 66..87),
            ("sdf_right", 87..108),
            ("object_translation", 108..111),
            ("object_rotation", 111..117),
        ];
        assert_eq!(l.spans().len(), expect.len());
        for (s, (name, r)) in l.spans().iter().zip(expect) {
            assert_eq!(s.field.name(), name);
            assert_eq!(s.range(), r);
        }
    }

    #[test]
    fn spans_tile_the_frame_without_overlap() {
        for l in FrameLayout::ALL {
            let mut covered = vec![0u8; l.dim()];
            for s in l.spans() {
                for c in &mut covered[s.range()] {
                    *c += 1;
                }
            }
            assert!(covered.iter().all(|&c| c <= 1), "{} overlaps", l.name());
            let unused = covered.iter().filter(|&&c| c == 0).count();
            let expected_unused = 2 * (PCA_SLOTS - l.pca_len());
            assert_eq!(unused, expected_unused, "{}", l.name());
        }
    }

    #[test]
    fn hot3d_reads_fifteen_components() {
        let l = FrameLayout::HOT3D_117;
        assert_eq!(l.range(Field::PosePca(Hand::Left)), Some(6..21));
        assert_eq!(l.range(Field::PosePca(Hand::Right)), Some(36..51));
        assert_eq!(l.mano_convention(), ManoConvention::Hot3d);
    }

    #[test]
    fn grasp_layout_is_the_hand_part() {
        let g = FrameLayout::GRASP_108;
        assert_eq!(g.dim(), 108);
        assert!(!g.has_object());
        for s in g.spans() {
            assert_eq!(FrameLayout::GRAB_117.span(s.field), Some(*s));
        }
        assert_eq!(FrameLayout::HOT3D_117.grasp_part().name(), "hot3d_grasp108");
    }

    #[test]
    fn unknown_name_lists_known_ones() {
        let e = FrameLayout::by_name("nope").unwrap_err().to_string();
        assert!(e.contains("grab117") && e.contains("grasp108"), "{e}");
    }
}
