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
    // Let it settle onto its contact skin first (a quarter second).
    for _ in 0..60 {
        w.step();
    }
    let settled = w.pose(b).translation.vector;
    for _ in 0..2400 {
        w.step();
    }
    let end = w.pose(b).translation.vector;
    let drift = (end - settled).norm();
    assert!(drift < 1e-3, "drift {drift} m: {:?}", end - settled);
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
        min_inertia: 1e-5,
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
        for (link, fk_link) in fk.iter().enumerate() {
            let (body, body_t_link) = model.link_body(link).unwrap();
            let sim = poses[body] * body_t_link;
            let want = base * fk_link;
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

/// Two PD-driven fingers (Allegro-sized links, ball pads of 1 cm) hanging from pivots beside
/// a 4 cm cube of `mass`; each motor saturates at `torque`. Returns how far the cube fell in
/// the second after it was let go, and in its second half (the first half lets the soft
/// contacts and the fingers settle under the load: about 1 cm).
fn squeeze(torque: f64, mass: f64, mu: f64) -> (f64, f64) {
    const L: f64 = 0.06;
    let finger = |name: &str, x: f64, axis: &str| {
        format!(
            r#"<link name="{name}"><inertial><mass value="0.03"/><origin xyz="0 0 -0.03"/>
                 <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
               <collision><origin xyz="0 0 -{L}"/><geometry><sphere radius="0.01"/></geometry></collision></link>
               <joint name="j_{name}" type="revolute"><parent link="base"/><child link="{name}"/>
                 <origin xyz="{x} 0 {L}"/><axis xyz="{axis}"/>
                 <limit lower="-1" upper="1" effort="1" velocity="3"/></joint>"#
        )
    };
    let urdf = format!(
        r#"<robot name="pinch"><link name="base"><inertial><mass value="0.4"/>
             <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link>
           {}{}</robot>"#,
        finger("left", -0.03, "0 -1 0"),
        finger("right", 0.03, "0 1 0")
    );
    let tree = flowhoi_retarget::tree::KinematicTree::from_urdf_str(&urdf, None).unwrap();
    let model = RobotModel::from_tree(&tree).unwrap();
    let mut w = world();
    w.add_ground(Point3::new(0.0, 0.0, -0.5), Vector3::z(), mu);
    let half: f64 = 0.02;
    let density = mass / (2.0 * half).powi(3);
    let cube = w.add_box(Vector3::repeat(half), Isometry3::identity(), density, mu);
    w.set_dynamic(cube, false);
    let gains = Gains {
        stiffness: 3.0,
        damping: 0.1,
        max_torque: torque,
    };
    let r = w
        .add_robot(
            &model,
            Isometry3::identity(),
            &[0.0, 0.0],
            &RobotSetup {
                gains,
                friction: mu,
                ..setup()
            },
        )
        .unwrap();
    // Targets 0.5 rad past contact: the motors saturate at `torque`.
    let target = [0.5, 0.5];
    for _ in 0..120 {
        w.drive_robot(r, &Isometry3::identity(), &target, &[0.0, 0.0]);
        w.step();
    }
    w.set_dynamic(cube, true);
    let start = w.pose(cube).translation.vector.z;
    let mut half_way = 0.0;
    for s in 0..240 {
        if s == 120 {
            half_way = w.pose(cube).translation.vector.z;
        }
        w.drive_robot(r, &Isometry3::identity(), &target, &[0.0, 0.0]);
        w.step();
    }
    let end = w.pose(cube).translation.vector.z;
    (start - end, half_way - end)
}

#[test]
fn a_box_pinched_by_two_pd_fingers_is_held_exactly_when_mu_times_the_grip_exceeds_its_weight() {
    // Each finger presses with N = τ / L (the pad below its pivot); friction holds the cube
    // while 2 μ N ≥ m g, i.e. τ ≥ m g L / (2 μ).
    let (mass, mu) = (0.1, 0.5);
    let critical = mass * 9.81 * 0.06 / (2.0 * mu);
    for (k, expect_held) in [(0.8, false), (1.5, true), (2.0, true), (4.0, true)] {
        let (fell, crept) = squeeze(k * critical, mass, mu);
        if expect_held {
            assert!(
                crept < 1e-3 && fell < 0.02,
                "with {k} x the critical grip it slid {fell} m ({crept} m in the last 0.5 s)"
            );
        } else {
            // The ground is 0.5 m below.
            assert!(
                fell > 0.45,
                "with {k} x the critical grip it fell only {fell} m"
            );
        }
    }
}
