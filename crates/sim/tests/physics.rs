//! Physics sanity against closed forms, and the robot's kinematics against the URDF tree.

use flowhoi_hoi_repr::Hand;
use flowhoi_sim::{Gains, RobotModel, RobotSetup, World, WorldConfig};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

fn world() -> World {
    World::new(&WorldConfig::default()).unwrap()
}

#[test]
fn a_box_resting_on_the_ground_drifts_less_than_a_millimetre_in_ten_seconds() {
    let mut w = world();
    w.add_ground(Point3::origin(), Vector3::z(), 0.5);
    let start = Isometry3::translation(0.0, 0.0, 0.05);
    let b = w.add_box(Vector3::repeat(0.05), start, 500.0, 0.5);
    // Let it settle onto its contact skin first.
    for _ in 0..24 {
        w.step();
    }
    let settled = w.pose(b).translation.vector;
    for _ in 0..2400 {
        w.step();
    }
    let end = w.pose(b).translation.vector;
    let drift = (end - settled).norm();
    assert!(drift < 1e-3, "drift {drift} m");
    assert!((settled.z - 0.05).abs() < 2e-3, "rests at {}", settled.z);
}

#[test]
fn a_box_dropped_from_ten_centimetres_lands_at_the_free_fall_time() {
    let mut w = world();
    w.add_ground(Point3::origin(), Vector3::z(), 0.5);
    let h = 0.10;
    let b = w.add_box(
        Vector3::repeat(0.02),
        Isometry3::translation(0.0, 0.0, 0.02 + h),
        500.0,
        0.5,
    );
    let expected = (2.0 * h / 9.81f64).sqrt();
    let mut landed = None;
    for _ in 0..480 {
        w.step();
        if w.contacts(b).support {
            landed = Some(w.time());
            break;
        }
    }
    let t = landed.expect("never landed");
    // Contact is detected within the prediction distance, at most one step early or late.
    assert!(
        (t - expected).abs() <= w.dt() + 1e-9,
        "landed at {t}, free fall {expected}"
    );
}

fn incline(angle: f64, mu: f64) -> f64 {
    let mut w = world();
    let rot = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), angle);
    // A big static slab tilted about y; the box sits on its top face.
    let slab = Isometry3::from_parts(Translation3::identity(), rot);
    w.add_static_box(Vector3::new(2.0, 1.0, 0.1), slab, mu);
    let up = rot * Vector3::z();
    let start = Isometry3::from_parts(Translation3::from(up * (0.1 + 0.02)), rot);
    let b = w.add_box(Vector3::repeat(0.02), start, 500.0, mu);
    for _ in 0..24 {
        w.step();
    }
    let p0 = w.pose(b).translation.vector;
    for _ in 0..480 {
        w.step();
    }
    (w.pose(b).translation.vector - p0).norm()
}

#[test]
fn a_box_on_an_incline_slides_exactly_when_tan_theta_exceeds_mu() {
    let mu: f64 = 0.5;
    let critical = mu.atan();
    let stays = incline(critical - 0.08, mu);
    let slides = incline(critical + 0.08, mu);
    assert!(stays < 2e-3, "moved {stays} m below the friction angle");
    assert!(
        slides > 0.1,
        "moved only {slides} m above the friction angle"
    );
}

fn setup() -> RobotSetup {
    RobotSetup {
        gains: Gains {
            stiffness: 3.0,
            damping: 0.1,
            max_torque: 0.7,
        },
        friction: 1.0,
        mass_scale: 1.0,
        touches_support: true,
    }
}

#[test]
fn the_simulated_allegro_hand_has_the_urdf_kinematics() {
    for side in [Hand::Right, Hand::Left] {
        let tree = flowhoi_retarget::allegro::tree(side).unwrap();
        let model = RobotModel::from_tree(&tree).unwrap();
        assert_eq!(model.dof_names().len(), 16);
        assert_eq!(model.num_bodies(), 17);
        let mass = model.mass();
        // The sum of the URDF's <mass> values.
        assert!((mass - 0.9735).abs() < 1e-5, "mass {mass}");
        let limits = tree.limits();
        let q: Vec<f64> = limits
            .iter()
            .enumerate()
            .map(|(i, (lo, hi))| lo + (hi - lo) * (0.2 + 0.6 * ((i * 7 % 11) as f64 / 11.0)))
            .collect();
        let base = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.9),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0),
        );
        let mut w = World::new(&WorldConfig {
            gravity: 0.0,
            ..WorldConfig::default()
        })
        .unwrap();
        let r = w.add_robot(&model, base, &q, &setup()).unwrap();
        let poses = w.robot_bodies(r);
        let fk = tree.link_poses(&q).unwrap();
        for link in 0..tree.num_links() {
            let (body, body_t_link) = model.link_body(link).unwrap();
            let sim = poses[body] * body_t_link;
            let want = base * fk[link];
            let e = (sim.translation.vector - want.translation.vector).norm();
            let a = sim.rotation.angle_to(&want.rotation);
            assert!(e < 1e-5 && a < 1e-4, "{side:?} link {link}: {e} m, {a} rad");
        }
        let measured = w.robot_q(r);
        for (m, want) in measured.iter().zip(&q) {
            assert!((m - want).abs() < 1e-4, "{measured:?} vs {q:?}");
        }
    }
}
