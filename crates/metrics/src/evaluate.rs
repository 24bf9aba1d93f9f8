//! The whole per-sequence evaluation (paper protocol) from typed inputs, and a set of
//! sequences evaluated in parallel into an [`EvalReport`].

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use flowhoi_hoi_repr::mesh::{ObjectMesh, edge_defects};
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::sdf::{SignMode, joint_distances};

use crate::error::{Error, Result};
use crate::feasibility::{FeasibilityFrame, feasibility};
use crate::grasp::{HandAtTransition, grasp_error};
use crate::kinematics::{
    angular_acceleration_and_jerk, final_displacement_error, mean_acceleration, mean_jerk,
};
use crate::physical::{
    FramePhysical, PhysicalConfig, PreparedObject, average_hands, frame_physical_unchecked,
    sequence_physical,
};
use crate::report::{EvalReport, PhyMisses, SequenceRow};

/// One hand over a sequence.
#[derive(Debug, Clone, Copy)]
pub struct HandTrack<'a> {
    /// Triangles of the **closed** hand mesh (the same every frame).
    pub faces: &'a [[u32; 3]],
    /// Closed-mesh vertices per frame, world frame, metres.
    pub vertices: &'a [Vec<Point3<f32>>],
    /// Surface area of the closed mesh, m².
    pub area: f64,
    /// Joints per frame (e.g. MANO's 21), world frame, metres.
    pub joints: &'a [Vec<Point3<f32>>],
    /// Global (wrist) orientation per frame.
    pub orientations: &'a [Matrix3<f32>],
    /// Parent-relative rotations of the finger joints per frame (e.g. MANO's 15), for the
    /// local angular acceleration; `None` leaves that metric out.
    pub local_rotations: Option<&'a [Vec<Matrix3<f32>>]>,
}

/// What a generated sequence is compared with (GE and FDE).
#[derive(Debug, Clone, Copy)]
pub struct Reference<'a> {
    /// Reference joints of both hands (left, right) at the transition frame.
    pub transition_joints: [&'a [Point3<f32>]; 2],
    /// Their signed distances to the object, metres.
    pub transition_distances: [&'a [f32]; 2],
    /// The reference object position at the last frame.
    pub final_object_position: Vector3<f32>,
}

/// One generated sequence.
#[derive(Debug, Clone, Copy)]
pub struct SequenceInput<'a> {
    /// A name for the report row.
    pub name: &'a str,
    /// Left and right hand.
    pub hands: [HandTrack<'a>; 2],
    /// The object mesh, object frame.
    pub object: &'a ObjectMesh,
    /// The object pose per frame.
    pub object_poses: &'a [ObjectPose],
    /// Frame rate, Hz (FlowHOI: 20).
    pub fps: f64,
    /// The transition frame `t_g`: frames from here on are interaction frames (FlowHOI: 50).
    pub transition_frame: usize,
    /// The reference, when there is one.
    pub reference: Option<Reference<'a>>,
}

/// Parameters of [`evaluate_sequence`].
///
/// # Example
/// ```
/// let c = flowhoi_metrics::evaluate::EvalConfig::default();
/// assert_eq!((c.ground_height, c.grasp_proximity), (0.0, 0.01));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalConfig {
    /// IV/ID/CR/IVU parameters (δ = 5 mm also serves Phy).
    pub physical: PhysicalConfig,
    /// Height of the ground plane (z), metres.
    pub ground_height: f32,
    /// A reference hand grasps if a joint is this close to the object, metres.
    pub grasp_proximity: f32,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            physical: PhysicalConfig::default(),
            ground_height: 0.0,
            grasp_proximity: 0.01,
        }
    }
}

fn check_len(what: String, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::LengthMismatch {
            what,
            expected,
            got,
        })
    }
}

/// All the paper-protocol metrics of one sequence: IV, ID, CR and IVU averaged over hands,
/// Phy, positional jerk of all joints, angular jerk of the wrists, the hand accelerations
/// (global: wrist position and orientation; local: joints relative to the wrist and, when
/// given, the finger joints' local rotations), and GE and FDE when a reference is given.
/// Joint 0 of each hand is its wrist (MANO / OpenPose order).
///
/// # Errors
/// [`Error::LengthMismatch`] naming the input whose frame count (or joint count) disagrees
/// with the object poses; errors of the metrics themselves (open meshes, NaN).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{mesh::{ObjectMesh, unit_cube}, object_pose::ObjectPose};
/// use flowhoi_metrics::evaluate::{EvalConfig, HandTrack, SequenceInput, evaluate_sequence};
/// use nalgebra::{Matrix3, Point3, Vector3};
/// let (v, f) = unit_cube();
/// let object = ObjectMesh::new(v.iter().map(|p| p * 0.1 + Vector3::z() * 0.05).collect(), f.clone())?;
/// // A 2 cm box "hand" resting on the object's top face, for 8 frames.
/// let verts: Vec<Vec<Point3<f32>>> = (0..8)
///     .map(|_| v.iter().map(|p| p * 0.02 + Vector3::new(0.0, 0.0, 0.11)).collect())
///     .collect();
/// let joints: Vec<Vec<Point3<f32>>> = verts.iter().map(|f| f.clone()).collect();
/// let rots = vec![Matrix3::identity(); 8];
/// let hand = HandTrack {
///     faces: &f, vertices: &verts, area: 0.0024, joints: &joints, orientations: &rots,
///     local_rotations: None,
/// };
/// let poses = vec![ObjectPose::identity(); 8];
/// let input = SequenceInput {
///     name: "box", hands: [hand, hand], object: &object, object_poses: &poses,
///     fps: 20.0, transition_frame: 2, reference: None,
/// };
/// let row = evaluate_sequence(&input, &EvalConfig::default())?;
/// assert_eq!(row.phy, Some(true));
/// assert_eq!(row.physical.unwrap().iv_cm3, 0.0);
/// assert!(row.jerk_m_s3.unwrap().abs() < 1e-9);
/// assert!(row.acc_global_m_s2.unwrap().abs() < 1e-9 && row.acc_local_rad_s2.is_none());
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn evaluate_sequence(input: &SequenceInput<'_>, config: &EvalConfig) -> Result<SequenceRow> {
    let n = input.object_poses.len();
    for (h, hand) in input.hands.iter().enumerate() {
        let side = ["left", "right"][h];
        check_len(format!("{side} hand vertex frames"), n, hand.vertices.len())?;
        check_len(format!("{side} hand joint frames"), n, hand.joints.len())?;
        check_len(
            format!("{side} hand orientations"),
            n,
            hand.orientations.len(),
        )?;
    }
    if n == 0 {
        return Err(Error::LengthMismatch {
            what: format!("frames of sequence {:?}", input.name),
            expected: 1,
            got: 0,
        });
    }
    let pitch = config.physical.voxel_pitch;
    if pitch.is_nan() || pitch <= 0.0 {
        return Err(Error::OutOfDomain {
            what: "voxel_pitch",
            value: f64::from(pitch),
            domain: "(0, inf)",
        });
    }
    let prepared = PreparedObject::new(input.object)?;
    let mut per_hand = Vec::with_capacity(2);
    for (h, hand) in input.hands.iter().enumerate() {
        let side = ["left", "right"][h];
        let defects = edge_defects(hand.faces);
        if !defects.is_empty() {
            return Err(Error::NotClosed {
                what: ["left hand", "right hand"][h],
                boundary_edges: defects.boundary,
                non_manifold_edges: defects.non_manifold,
            });
        }
        let mut frames: Vec<FramePhysical> = Vec::with_capacity(n);
        for (t, pose) in input.object_poses.iter().enumerate() {
            let v = &hand.vertices[t];
            if let Some(f) = hand
                .faces
                .iter()
                .find(|f| f.iter().any(|&i| i as usize >= v.len()))
            {
                return Err(Error::LengthMismatch {
                    what: format!("{side} hand vertices at frame {t} (face {f:?})"),
                    expected: f.iter().map(|&i| i as usize + 1).max().unwrap_or(0),
                    got: v.len(),
                });
            }
            if let Some(i) = v.iter().position(|p| !p.iter().all(|x| x.is_finite())) {
                return Err(Error::NonFinite {
                    what: format!("{side} hand vertices at frame {t}"),
                    index: i,
                });
            }
            frames.push(frame_physical_unchecked(
                v,
                hand.faces,
                hand.area,
                &prepared,
                pose,
                &config.physical,
            )?);
        }
        per_hand.push(sequence_physical(&frames));
    }
    let physical = average_hands(&per_hand[0], &per_hand[1]);

    // Phy: signed joint distances of both hands and the lowest object point per frame.
    let mut dists = Vec::with_capacity(n);
    let mut heights = Vec::with_capacity(n);
    for (t, pose) in input.object_poses.iter().enumerate() {
        let mut d = joint_distances(
            input.object,
            pose,
            &input.hands[0].joints[t],
            SignMode::Signed,
        )?;
        d.extend(joint_distances(
            input.object,
            pose,
            &input.hands[1].joints[t],
            SignMode::Signed,
        )?);
        dists.push(d);
        heights.push(
            input
                .object
                .vertices()
                .iter()
                .map(|p| pose.transform_point(p).z)
                .fold(f32::INFINITY, f32::min),
        );
    }
    let frames: Vec<FeasibilityFrame<'_>> = dists
        .iter()
        .zip(&heights)
        .enumerate()
        .map(|(t, (d, &h))| FeasibilityFrame {
            joint_distances: d,
            interacting: t >= input.transition_frame,
            object_min_height: h,
        })
        .collect();
    let phy = feasibility(
        &frames,
        config.physical.contact_threshold,
        config.ground_height,
    )?;

    // Jerk: every joint of both hands, and both wrists' orientations.
    let mut jerks = Vec::new();
    for hand in &input.hands {
        let k = hand.joints[0].len();
        for (t, j) in hand.joints.iter().enumerate() {
            check_len(format!("joints at frame {t}"), k, j.len())?;
        }
        for joint in 0..k {
            let traj: Vec<Vector3<f64>> = hand
                .joints
                .iter()
                .map(|j| j[joint].coords.cast::<f64>())
                .collect();
            jerks.push(mean_jerk(&traj, input.fps)?);
        }
    }
    let mut angular = Vec::with_capacity(2);
    let mut acc_rot = Vec::with_capacity(2);
    for hand in &input.hands {
        let (acc, jerk) = angular_acceleration_and_jerk(hand.orientations, input.fps)?;
        angular.push(jerk);
        acc_rot.push(acc);
    }
    // Accelerations: wrists (global), joints relative to their wrist (local).
    let (mut acc_global, mut acc_local) = (Vec::new(), Vec::new());
    for hand in &input.hands {
        let wrist: Vec<Vector3<f64>> = hand
            .joints
            .iter()
            .map(|j| j[0].coords.cast::<f64>())
            .collect();
        acc_global.push(mean_acceleration(&wrist, input.fps)?);
        for joint in 1..hand.joints[0].len() {
            let rel: Vec<Vector3<f64>> = hand
                .joints
                .iter()
                .zip(&wrist)
                .map(|(j, w)| j[joint].coords.cast::<f64>() - w)
                .collect();
            acc_local.push(mean_acceleration(&rel, input.fps)?);
        }
    }
    let mut acc_local_rot = Vec::new();
    for (h, hand) in input.hands.iter().enumerate() {
        let Some(rots) = hand.local_rotations else {
            continue;
        };
        check_len(
            format!("{} hand local rotation frames", ["left", "right"][h]),
            n,
            rots.len(),
        )?;
        let k = rots[0].len();
        for joint in 0..k {
            let mut seq = Vec::with_capacity(n);
            for (t, r) in rots.iter().enumerate() {
                check_len(format!("local rotations at frame {t}"), k, r.len())?;
                seq.push(r[joint]);
            }
            acc_local_rot.push(angular_acceleration_and_jerk(&seq, input.fps)?.0);
        }
    }
    let avg = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);

    let mut row = SequenceRow::new(input.name);
    row.physical = Some(physical);
    row.phy = Some(phy.feasible);
    row.phy_misses = Some(PhyMisses {
        frames: phy.frames_without_contact,
        nearest_m: phy
            .nearest_without_contact
            .iter()
            .map(|&d| f64::from(d))
            .collect(),
        frames_below_ground: phy.frames_below_ground.len(),
    });
    row.jerk_m_s3 = Some(jerks.iter().sum::<f64>() / jerks.len().max(1) as f64);
    row.angular_jerk_rad_s3 = avg(&angular);
    row.acc_global_m_s2 = avg(&acc_global);
    row.acc_local_m_s2 = avg(&acc_local);
    row.acc_global_rad_s2 = avg(&acc_rot);
    row.acc_local_rad_s2 = avg(&acc_local_rot);
    if let Some(r) = &input.reference {
        let tg = input.transition_frame.min(n - 1);
        let hands: Vec<HandAtTransition<'_>> = (0..2)
            .map(|h| HandAtTransition {
                generated: &input.hands[h].joints[tg],
                reference: r.transition_joints[h],
                reference_distances: r.transition_distances[h],
            })
            .collect();
        row.ge_m = Some(grasp_error(&hands, config.grasp_proximity)?);
        let last = input.object_poses[n - 1].world_t_obj().cast::<f64>();
        row.fde_m = Some(final_displacement_error(
            &[last],
            &[r.final_object_position.cast::<f64>()],
        )?);
    }
    Ok(row)
}

/// [`evaluate_sequence`] over a set of sequences, in parallel across sequences (rayon's
/// global pool), rows in input order.
///
/// # Errors
/// [`Error::InSequence`] naming the first failing sequence (in input order).
pub fn evaluate(inputs: &[SequenceInput<'_>], config: &EvalConfig) -> Result<EvalReport> {
    let rows = inputs
        .par_iter()
        .map(|s| {
            evaluate_sequence(s, config).map_err(|e| Error::InSequence {
                name: s.name.to_string(),
                source: Box::new(e),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(EvalReport::new(rows))
}

#[cfg(test)]
mod tests {
    use super::*;
    use flowhoi_hoi_repr::mesh::unit_cube;

    struct Fixture {
        object: ObjectMesh,
        faces: Vec<[u32; 3]>,
        verts: Vec<Vec<Point3<f32>>>,
        rots: Vec<Matrix3<f32>>,
        poses: Vec<ObjectPose>,
    }

    fn fixture(frames: usize) -> Fixture {
        let (v, f) = unit_cube();
        let object = ObjectMesh::new(
            v.iter().map(|p| p * 0.1 + Vector3::z() * 0.05).collect(),
            f.clone(),
        )
        .unwrap();
        let verts = (0..frames)
            .map(|t| {
                v.iter()
                    .map(|p| p * 0.02 + Vector3::new(0.0, 0.0, 0.105 + 0.001 * t as f32))
                    .collect()
            })
            .collect();
        Fixture {
            object,
            faces: f,
            verts,
            rots: vec![Matrix3::identity(); frames],
            poses: vec![ObjectPose::identity(); frames],
        }
    }

    fn input<'a>(fx: &'a Fixture, faces: &'a [[u32; 3]]) -> SequenceInput<'a> {
        let hand = HandTrack {
            faces,
            vertices: &fx.verts,
            area: 0.0024,
            joints: &fx.verts,
            orientations: &fx.rots,
            local_rotations: None,
        };
        SequenceInput {
            name: "s",
            hands: [hand, hand],
            object: &fx.object,
            object_poses: &fx.poses,
            fps: 20.0,
            transition_frame: 2,
            reference: None,
        }
    }

    #[test]
    fn a_box_pressed_into_the_top_face_has_the_closed_form_volume() {
        let fx = fixture(6);
        let row = evaluate_sequence(&input(&fx, &fx.faces), &EvalConfig::default()).unwrap();
        // Frame t: the 2 cm box spans z in [0.095 + 0.001 t, 0.115 + 0.001 t]; the object's
        // top is z = 0.1, so the overlap is 4 cm² × (5 − t) mm.
        let want: f64 = (0..6).map(|t| 0.4 * (5 - t) as f64).sum::<f64>() / 6.0;
        let p = row.physical.unwrap();
        assert!((p.iv_cm3 - want).abs() < 1e-6, "{} vs {want}", p.iv_cm3);
        assert_eq!(row.phy, Some(true));
    }

    #[test]
    fn a_box_rising_off_the_top_face_fails_phy_at_the_frames_it_leaves() {
        // The 2 cm box's lowest joints are at z = 0.095 + 0.001 t, 0.001 t − 5 mm above the
        // object's top: more than 5 mm from frame 11 on.
        let fx = fixture(14);
        let row = evaluate_sequence(&input(&fx, &fx.faces), &EvalConfig::default()).unwrap();
        assert_eq!(row.phy, Some(false));
        let m = row.phy_misses.clone().unwrap();
        assert_eq!(m.frames, vec![11, 12, 13]);
        assert_eq!(m.first_frame(), Some(11));
        assert_eq!(m.frames_below_ground, 0);
        for (d, t) in m.nearest_m.iter().zip(11..) {
            assert!(
                (d - (0.001 * t as f64 - 0.005)).abs() < 1e-6,
                "frame {t}: {d}"
            );
        }
        assert!((m.worst_gap_m().unwrap() - 0.008).abs() < 1e-6);
        let report = EvalReport::new(vec![row]);
        let csv = report.to_csv();
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let cells: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
        let col = |name: &str| cells[header.iter().position(|h| *h == name).unwrap()];
        assert_eq!(col("phy"), "0");
        assert_eq!(col("phy_missed_frames"), "3");
        assert_eq!(col("phy_first_miss"), "11");
        assert!((col("phy_worst_gap_m").parse::<f64>().unwrap() - 0.008).abs() < 1e-6);
    }

    #[test]
    fn local_rotations_give_the_local_angular_acceleration() {
        use flowhoi_hoi_repr::rotation::rotmat_from_axis_angle;
        let fx = fixture(8);
        // Every finger joint spins up about z with angular acceleration 4 rad/s².
        let rots: Vec<Vec<Matrix3<f32>>> = (0..8)
            .map(|t| {
                let s = t as f32 / 20.0;
                vec![rotmat_from_axis_angle(&Vector3::new(0.0, 0.0, 0.5 * 4.0 * s * s)); 15]
            })
            .collect();
        let mut inp = input(&fx, &fx.faces);
        for h in &mut inp.hands {
            h.local_rotations = Some(&rots);
        }
        let row = evaluate_sequence(&inp, &EvalConfig::default()).unwrap();
        let a = row.acc_local_rad_s2.unwrap();
        // Forward-difference velocities with the last one repeated: the edges pull the mean
        // below 4.
        assert!(a > 2.5 && a < 4.5, "{a}");
        // The box moves at constant speed: no positional or global angular acceleration.
        assert!(row.acc_global_m_s2.unwrap() < 1e-6 && row.acc_global_rad_s2.unwrap() < 1e-9);
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let fx = fixture(6);
        let mut short = fixture(6);
        short.poses.pop();
        let e = evaluate_sequence(&input(&short, &short.faces), &EvalConfig::default());
        assert!(matches!(e, Err(Error::LengthMismatch { .. })), "{e:?}");
        let open = &fx.faces[..11];
        let e = evaluate_sequence(&input(&fx, open), &EvalConfig::default());
        assert!(
            matches!(
                e,
                Err(Error::NotClosed {
                    what: "left hand",
                    ..
                })
            ),
            "{e:?}"
        );
        let mut nan = fixture(6);
        nan.verts[3][2].x = f32::NAN;
        let e = evaluate(&[input(&nan, &nan.faces)], &EvalConfig::default());
        match e {
            Err(Error::InSequence { name, source }) => {
                assert_eq!(name, "s");
                assert!(
                    matches!(*source, Error::NonFinite { index: 2, .. }),
                    "{source:?}"
                );
            }
            other => panic!("{other:?}"),
        }
    }
}
