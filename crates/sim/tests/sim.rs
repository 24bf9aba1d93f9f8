//! The tracking controller, determinism and the typed errors of bad input.

use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::mesh::{ObjectMesh, unit_cube};
use flowhoi_retarget::{HandRetargeter, RetargetConfig};
use flowhoi_sim::{Error, HandMotion, Scenario, SimConfig, SimSequence};
use nalgebra::{Isometry3, Point3};

/// A 6 cm cube mesh.
fn cube() -> ObjectMesh {
    let (v, f) = unit_cube();
    ObjectMesh::new(v.iter().map(|p| p * 0.06).collect(), f).unwrap()
}

/// The embedded MANO hand closing into a fist over `frames` frames (20 Hz) while the wrist
/// moves 10 cm and turns, retargeted to the right Allegro hand; 0.5 m above the ground.
fn free_space_motion(frames: usize) -> HandMotion {
    let targets = flowhoi_retarget::synthetic::embedded_open_to_fist(Hand::Right, frames).unwrap();
    let hand = flowhoi_retarget::allegro::hand(Hand::Right).unwrap();
    let solver = HandRetargeter::new(hand, RetargetConfig::default()).unwrap();
    let r = solver.solve_trajectory(&targets).unwrap();
    let mut m = HandMotion::from_retargeted(Hand::Right, &r);
    for b in &mut m.base {
        b.translation.vector.z += 0.5;
    }
    m
}

/// `motion` with the cube resting 2 m away: free space for the hand.
fn free_space(motion: HandMotion) -> SimSequence {
    let t = motion.base.len();
    SimSequence {
        name: "free space".into(),
        fps: 20.0,
        object: cube(),
        object_poses: vec![Isometry3::translation(2.0, 0.0, 0.03); t],
        hands: vec![motion],
        grasp_frame: 49.min(t - 1),
        scale: 1.0,
    }
}

fn nominal() -> SimConfig {
    let mut c = SimConfig::default();
    c.randomization.enabled = false;
    c.protocol.trials = 1;
    c
}

#[test]
fn the_pd_controller_tracks_a_free_space_trajectory() {
    let seq = free_space(free_space_motion(200));
    let s = Scenario::new(&seq, &nominal()).unwrap();
    let o = s.run_trial(0);
    eprintln!(
        "free space, nominal: joint RMS {:.4} rad, wrist error {:.2e} m",
        o.joint_rms, o.wrist_error
    );
    assert!(o.joint_rms <= 0.05, "joint RMS {} rad", o.joint_rms);
    assert!(o.wrist_error <= 0.005, "wrist error {} m", o.wrist_error);
    assert_eq!(o.contact_frames, 0);
    // With the default randomisation (gains, masses, noise) it still tracks.
    let mut c = SimConfig::default();
    c.protocol.trials = 1;
    let o = Scenario::new(&seq, &c).unwrap().run_trial(3);
    eprintln!("free space, randomised: joint RMS {:.4} rad", o.joint_rms);
    assert!(
        o.joint_rms <= 0.05,
        "randomised: joint RMS {} rad",
        o.joint_rms
    );
}

#[test]
fn the_same_seed_gives_the_same_bits_and_trials_differ() {
    let seq = free_space(free_space_motion(40));
    let c = SimConfig::default();
    let s = Scenario::new(&seq, &c).unwrap();
    let (a, fa) = s.run_trial_recorded(1);
    let (b, fb) = Scenario::new(&seq, &c).unwrap().run_trial_recorded(1);
    assert_eq!(a, b);
    assert_eq!(fa, fb);
    let other = s.run_trial(2);
    assert_ne!(a.drawn, other.drawn);
    let mut c2 = c;
    c2.protocol.seed = 7;
    assert_ne!(
        Scenario::new(&seq, &c2).unwrap().run_trial(1).drawn,
        a.drawn
    );
}

#[test]
fn a_cube_left_alone_is_never_lifted() {
    // The hand sweeps past 2 m away: the cube stays on the ground; a typed failure.
    let seq = free_space(free_space_motion(60));
    let o = Scenario::new(&seq, &nominal()).unwrap().run_trial(0);
    assert!(!o.success);
    assert_eq!(
        o.failure.map(|f| f.cause),
        Some(flowhoi_sim::FailureCause::NeverLifted)
    );
    assert!(o.max_lift.abs() < 0.005, "lift {}", o.max_lift);
    assert_eq!(o.holding_time, 0.0);
}

#[test]
fn bad_input_gets_typed_errors_naming_the_item() {
    let good = free_space(free_space_motion(20));
    let c = nominal();
    // A flat mesh has no volume.
    let flat = ObjectMesh::new(
        vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.1, 0.0, 0.0),
            Point3::new(0.0, 0.1, 0.0),
            Point3::new(0.1, 0.1, 0.0),
        ],
        vec![[0, 1, 2], [1, 3, 2]],
    )
    .unwrap();
    for shape in [
        flowhoi_sim::ObjectShape::ConvexDecomposition,
        flowhoi_sim::ObjectShape::ConvexHull,
    ] {
        let mut cc = c;
        cc.object.shape = shape;
        let seq = SimSequence {
            object: flat.clone(),
            ..good.clone()
        };
        let e = Scenario::new(&seq, &cc).unwrap_err();
        assert!(matches!(e, Error::Mesh { .. }), "{e}");
    }
    // NaN poses, named with their frame.
    let mut seq = good.clone();
    seq.object_poses[3].translation.vector.y = f64::NAN;
    let e = Scenario::new(&seq, &c).unwrap_err();
    assert!(
        matches!(&e, Error::NonFinite { frame: 3, what, .. } if what == "object pose"),
        "{e}"
    );
    let mut seq = good.clone();
    seq.hands[0].joints[5][2] = f64::INFINITY;
    let e = Scenario::new(&seq, &c).unwrap_err();
    assert!(
        matches!(&e, Error::NonFinite { frame: 5, what, .. } if what == "right joint 2"),
        "{e}"
    );
    // A sequence shorter than its grasp frame.
    let mut seq = good.clone();
    seq.grasp_frame = 20;
    let e = Scenario::new(&seq, &c).unwrap_err();
    assert!(e.to_string().contains("grasp frame 20"), "{e}");
    // Two right hands, an unknown side.
    let mut seq = good.clone();
    seq.hands.push(seq.hands[0].clone());
    assert!(
        Scenario::new(&seq, &c)
            .unwrap_err()
            .to_string()
            .contains("two Right hands")
    );
    assert!(
        matches!(HandMotion::parse_side("middle"), Err(Error::UnknownSide(s)) if s == "middle")
    );
    assert_eq!(HandMotion::parse_side("LEFT").unwrap(), Hand::Left);
    // Non-finite and out-of-range config values name their field.
    let mut cc = c;
    cc.robot.stiffness = f64::NAN;
    let e = Scenario::new(&good, &cc).unwrap_err();
    assert!(
        matches!(&e, Error::Config { field, .. } if field == "robot.stiffness"),
        "{e}"
    );
    let mut cc = c;
    cc.randomization.friction = [1.2, 0.8];
    let e = Scenario::new(&good, &cc).unwrap_err();
    assert!(
        matches!(&e, Error::Config { field, .. } if field == "randomization.friction"),
        "{e}"
    );
    let mut cc = c;
    cc.world.physics_hz = 0.0;
    assert!(Scenario::new(&good, &cc).is_err());
}

#[test]
fn a_simulation_that_explodes_is_a_failed_trial_not_a_panic() {
    // The hand jumps 3 m in one frame (60 m/s) through a cube on its path, which is flung
    // away faster than any manipulation moves.
    let mut seq = free_space(free_space_motion(40));
    let palm = seq.hands[0].base[10].translation.vector;
    seq.object_poses = vec![Isometry3::translation(palm.x + 1.5, palm.y, palm.z); 40];
    for b in &mut seq.hands[0].base[11..] {
        b.translation.vector.x += 3.0;
    }
    let mut c = nominal();
    c.protocol.fix_object_until_grasp = false;
    c.world.gravity = 0.0;
    let o = Scenario::new(&seq, &c).unwrap().run_trial(0);
    assert!(!o.success);
    assert_eq!(
        o.failure.map(|f| f.cause),
        Some(flowhoi_sim::FailureCause::Blowup),
        "{o:?}"
    );
}

#[test]
fn the_hold_test_drops_an_object_the_hand_does_not_touch_and_refuses_bad_input() {
    let seq = free_space(free_space_motion(40));
    let s = Scenario::new(&seq, &nominal()).unwrap();
    let o = s.hold_test(20, 0.5).unwrap();
    // Nothing holds the cube: it falls freely, ½ g t² in 0.5 s (and 1 cm in 45 ms).
    assert!(!o.held, "{o:?}");
    assert_eq!(o.grip_bodies, 0);
    assert!((o.displacement - 0.5 * 9.81 * 0.25).abs() < 0.02, "{o:?}");
    assert!(
        o.moved_1cm_at.is_some_and(|t| (t - 0.045).abs() < 0.005),
        "{o:?}"
    );
    assert!(o.lost_contact_at.is_some_and(|t| t < 0.01), "{o:?}");
    for (frame, seconds) in [(40, 1.0), (0, 0.0), (0, f64::NAN), (0, 100.0)] {
        let e = s.hold_test(frame, seconds).unwrap_err();
        assert!(
            matches!(&e, Error::Sequence { sequence, .. } if sequence == "free space"),
            "{e}"
        );
    }
}

#[test]
fn the_reference_penetration_finds_a_link_inside_the_object_and_nothing_apart() {
    let mut seq = free_space(free_space_motion(40));
    let g = seq.grasp_frame;
    let s = Scenario::new(&seq, &nominal()).unwrap();
    // The cube 2 m away: no link inside it.
    let apart = s.reference_penetration(g).unwrap();
    assert_eq!(apart.len(), 1);
    assert_eq!(apart[0].len(), 17, "the root and 16 links");
    assert!(apart[0].iter().all(|&d| d == 0.0), "{apart:?}");
    // The cube centred on the wrist: the root is inside it, no deeper than the cube is
    // wide plus the palm, and the links far from the palm are not.
    seq.object_poses[g] =
        Isometry3::from_parts(seq.hands[0].base[g].translation, Default::default());
    let s = Scenario::new(&seq, &nominal()).unwrap();
    let d = &s.reference_penetration(g).unwrap()[0];
    eprintln!(
        "depths with the cube on the wrist, mm: {:?}",
        d.iter().map(|x| x * 1e3).collect::<Vec<_>>()
    );
    assert!(d[0] > 0.0 && d[0] < 0.06 + 0.1, "root depth {} m", d[0]);
    assert!(d.iter().all(|x| x.is_finite() && *x >= 0.0));
    assert!(
        d.contains(&0.0),
        "a fingertip 10 cm out is not inside a 6 cm cube: {d:?}"
    );
    let e = s.reference_penetration(40).unwrap_err();
    assert!(
        matches!(&e, Error::Sequence { sequence, .. } if sequence == "free space"),
        "{e}"
    );
}
