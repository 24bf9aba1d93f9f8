//! Integration tests of flowhoi-retarget: URDF kinematics against pinocchio, the retargeting
//! targets on reachable ground truth, joint limits, the left hand, the arm, outputs and errors.

use flowhoi_hoi_repr::Hand;
use flowhoi_retarget::arm::{ArmConfig, ArmIk};
use flowhoi_retarget::hand::{HandTargets, RingOffset, mean_joint_jerk};
use flowhoi_retarget::{Error, HandRetargeter, KinematicTree, RetargetConfig, allegro, synthetic};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

fn fixture() -> serde_json::Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/allegro_fk.json"
    ))
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

#[test]
fn allegro_trees_have_the_documented_structure() {
    for side in [Hand::Right, Hand::Left] {
        let tree = allegro::tree(side).unwrap();
        assert_eq!(tree.num_links(), 23);
        assert_eq!(
            tree.num_dofs(),
            16,
            "fixed joints are not degrees of freedom"
        );
        assert_eq!(tree.joints().len(), 22);
        let limits = tree.limits();
        let l = |name: &str| limits[tree.dof_index(name).unwrap()];
        assert_eq!(l("joint_0.0"), (-0.47, 0.47));
        assert_eq!(l("joint_12.0"), (0.263, 1.396));
        assert_eq!(l("joint_15.0"), (-0.162, 1.719));
        // Every visual mesh resolves to a bundled file.
        let mut meshes = 0;
        for link in 0..tree.num_links() {
            meshes += tree.visual_meshes(link).unwrap().len();
        }
        assert_eq!(meshes, 21, "{side:?}");
    }
}

#[test]
fn forward_kinematics_matches_pinocchio() {
    let fx = fixture();
    for (side, key) in [(Hand::Right, "right"), (Hand::Left, "left")] {
        let tree = allegro::tree(side).unwrap();
        for case in fx[key]["cases"].as_array().unwrap() {
            let names: Vec<&str> = case["q"]
                .as_object()
                .unwrap()
                .keys()
                .map(|k| k.as_str())
                .collect();
            let values: Vec<f64> = names
                .iter()
                .map(|n| case["q"][*n].as_f64().unwrap())
                .collect();
            let q = tree.dofs_from_named(&names, &values).unwrap();
            let poses = tree.link_poses(&q).unwrap();
            let links = case["links"].as_object().unwrap();
            assert_eq!(links.len(), tree.num_links());
            for (name, expect) in links {
                let pose = poses[tree.link_index(name).unwrap()];
                let t: Vec<f64> = expect["translation"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect();
                let err = (pose.translation.vector - Vector3::new(t[0], t[1], t[2])).norm();
                assert!(err < 1e-9, "{key} {name}: translation off by {err}");
                let rows = expect["rotation"].as_array().unwrap();
                let r = Matrix3::from_fn(|i, j| rows[i][j].as_f64().unwrap());
                let rerr = (pose.rotation.to_rotation_matrix().matrix() - r).norm();
                assert!(rerr < 1e-9, "{key} {name}: rotation off by {rerr}");
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]
    #[test]
    fn position_jacobian_matches_finite_differences(seed in proptest::collection::vec(0.0f64..1.0, 16)) {
        let tree = allegro::tree(Hand::Right).unwrap();
        let q: Vec<f64> = tree.limits().iter().zip(&seed).map(|((lo, hi), u)| lo + (hi - lo) * u).collect();
        for link in ["link_3.0_tip", "link_15.0_tip", "link_10.0"] {
            let l = tree.link_index(link).unwrap();
            let jac = tree.link_position_jacobian(&q, l).unwrap();
            for d in 0..16 {
                let h = 1e-6;
                let (mut qp, mut qm) = (q.clone(), q.clone());
                qp[d] += h;
                qm[d] -= h;
                let fd = (tree.link_poses(&qp).unwrap()[l].translation.vector
                    - tree.link_poses(&qm).unwrap()[l].translation.vector) / (2.0 * h);
                for r in 0..3 {
                    prop_assert!((fd[r] - jac[r][d]).abs() < 1e-7, "{link} dof {d} row {r}");
                }
            }
        }
    }
}

fn joint_error(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let (mut s, mut n) = (0.0, 0);
    for (x, y) in a.iter().zip(b) {
        for (u, v) in x.iter().zip(y) {
            s += (u - v).abs();
            n += 1;
        }
    }
    s / n as f64
}

fn reachable_case(side: Hand) {
    let hand = allegro::hand(side).unwrap();
    let (truth, _bases, targets) = synthetic::reachable_trajectory(&hand, 200, 0.05).unwrap();
    let config = RetargetConfig {
        keypoint_scale: 1.0,
        ..RetargetConfig::default()
    };
    let solver = HandRetargeter::new(hand, config).unwrap();
    let out = solver.solve_trajectory(&targets).unwrap();
    let kp = out.mean_keypoint_error();
    let je = joint_error(&out.joints, &truth);
    assert!(out.reports[0].converged, "{:?}", out.reports[0]);
    assert!(kp <= 1e-3, "{side:?}: mean keypoint error {kp} m");
    assert!(je <= 0.01, "{side:?}: mean joint error {je} rad");
    // Streaming recovers the same trajectory, a little less exactly.
    let stream = solver.solve_streaming(&targets).unwrap();
    assert!(
        stream.mean_keypoint_error() <= 2e-3,
        "{}",
        stream.mean_keypoint_error()
    );
}

#[test]
fn reachable_ground_truth_is_recovered_right() {
    reachable_case(Hand::Right);
}

#[test]
fn reachable_ground_truth_is_recovered_left() {
    reachable_case(Hand::Left);
}

fn within_limits(tree: &KinematicTree, joints: &[Vec<f64>]) -> bool {
    let limits = tree.limits();
    joints.iter().all(|q| {
        q.iter()
            .zip(&limits)
            .all(|(v, (lo, hi))| *v >= *lo && *v <= *hi)
    })
}

#[test]
fn human_fist_respects_limits_and_whole_trajectory_is_smoother() {
    for side in [Hand::Right, Hand::Left] {
        let targets = synthetic::embedded_open_to_fist(side, 90).unwrap();
        let solver =
            HandRetargeter::new(allegro::hand(side).unwrap(), RetargetConfig::default()).unwrap();
        let whole = solver.solve_trajectory(&targets).unwrap();
        let stream = solver.solve_streaming(&targets).unwrap();
        let tree = solver.hand().tree();
        assert!(
            within_limits(tree, &whole.joints),
            "{side:?} whole trajectory"
        );
        assert!(within_limits(tree, &stream.joints), "{side:?} streaming");
        // The hand closes: the index flexion grows by more than a radian.
        let flex = tree
            .dof_index(if side == Hand::Right {
                "joint_2.0"
            } else {
                "joint_10.0"
            })
            .unwrap();
        assert!(
            whole.joints[89][flex] - whole.joints[0][flex] > 1.0,
            "{side:?}"
        );
        // Human → robot is not exact, but stays within a few centimetres (robot scale).
        assert!(
            whole.mean_keypoint_error() < 0.03,
            "{}",
            whole.mean_keypoint_error()
        );
        let (jw, js) = (
            mean_joint_jerk(&whole.joints, 30.0),
            mean_joint_jerk(&stream.joints, 30.0),
        );
        assert!(jw < js, "{side:?}: jerk whole {jw} vs streaming {js}");
    }
}

#[test]
fn extreme_targets_never_violate_limits() {
    let mut targets = synthetic::embedded_open_to_fist(Hand::Right, 10)
        .unwrap()
        .frames()
        .to_vec();
    // Pull every fingertip through the palm: the solver must stop at the limits.
    for f in &mut targets {
        for k in [4usize, 8, 12, 16, 20] {
            f[k] = [f[0][0] - 0.05, f[0][1] - 0.08, f[0][2]];
        }
    }
    let solver = HandRetargeter::new(allegro::right().unwrap(), RetargetConfig::default()).unwrap();
    let out = solver
        .solve_trajectory(&HandTargets::new(targets).unwrap())
        .unwrap();
    assert!(within_limits(solver.hand().tree(), &out.joints));
    let limits = solver.hand().tree().limits();
    let at_bound = out
        .joints
        .iter()
        .flatten()
        .zip(limits.iter().cycle())
        .filter(|(v, (lo, hi))| (**v - lo).abs() < 1e-9 || (**v - hi).abs() < 1e-9)
        .count();
    assert!(at_bound > 0, "some joints should rest on a limit");
}

#[test]
fn ring_offset_matches_robot_spacing() {
    let targets = synthetic::embedded_open_to_fist(Hand::Right, 3).unwrap();
    let base = RetargetConfig::default();
    let none = HandRetargeter::new(
        allegro::right().unwrap(),
        RetargetConfig {
            ring_offset: RingOffset::None,
            ..base.clone()
        },
    )
    .unwrap()
    .solve_trajectory(&targets)
    .unwrap();
    let matched = HandRetargeter::new(allegro::right().unwrap(), base)
        .unwrap()
        .solve_trajectory(&targets)
        .unwrap();
    // The robot's ring knuckle is 43.5 mm from the middle one, the scaled MANO one closer:
    // offsetting the targets lowers the ring finger's error.
    let ring = matched
        .mapped_keypoints
        .iter()
        .position(|&k| k == 13)
        .unwrap();
    assert!(matched.keypoint_errors[0][ring] < none.keypoint_errors[0][ring]);
}

#[test]
fn outputs_round_trip_through_npz_and_json() {
    let targets = synthetic::embedded_open_to_fist(Hand::Right, 8).unwrap();
    let solver = HandRetargeter::new(allegro::right().unwrap(), RetargetConfig::default()).unwrap();
    let out = solver.solve_trajectory(&targets).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let npz = dir.path().join("retarget.npz");
    out.write_npz(&npz).unwrap();
    let joints: flowhoi_hoi_repr::npy::NpyArray<f64> =
        flowhoi_hoi_repr::npy::read_npz_array(&npz, "joints").unwrap();
    assert_eq!(joints.shape(), &[8, 16]);
    assert_eq!(joints.data(), out.joints.concat().as_slice());
    let pose: flowhoi_hoi_repr::npy::NpyArray<f64> =
        flowhoi_hoi_repr::npy::read_npz_array(&npz, "wrist_pose").unwrap();
    assert_eq!(pose.shape(), &[8, 4, 4]);
    let json = dir.path().join("retarget.json");
    out.write_json(&json).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["joint_names"][0], "joint_0.0");
    assert_eq!(v["frames"], 8);
    // Writing into a missing folder fails with a typed error and leaves nothing behind.
    let bad = dir.path().join("missing/out.json");
    assert!(matches!(out.write_json(&bad), Err(Error::Io { .. })));
    assert!(!bad.exists());
}

#[test]
fn determinism() {
    let targets = synthetic::embedded_open_to_fist(Hand::Left, 40).unwrap();
    let solver = HandRetargeter::new(allegro::left().unwrap(), RetargetConfig::default()).unwrap();
    let a = solver.solve_trajectory(&targets).unwrap();
    let b = solver.solve_trajectory(&targets).unwrap();
    assert_eq!(a.joints, b.joints);
}

#[test]
fn bad_inputs_get_typed_errors() {
    let mut frames = synthetic::embedded_open_to_fist(Hand::Right, 3)
        .unwrap()
        .frames()
        .to_vec();
    frames[2][7][1] = f64::NAN;
    match HandTargets::new(frames.clone()) {
        Err(Error::NonFinite { frame, index, .. }) => assert_eq!((frame, index), (2, 22)),
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        HandTargets::from_flat(&[0.0; 62]),
        Err(Error::ShapeMismatch { .. })
    ));
    assert!(matches!(
        HandTargets::new(vec![]),
        Err(Error::EmptyTrajectory { .. })
    ));
    // Degenerate hand: all keypoints at one point.
    let solver = HandRetargeter::new(allegro::right().unwrap(), RetargetConfig::default()).unwrap();
    let flat = HandTargets::new(vec![[[0.1, 0.2, 0.3]; 21]]).unwrap();
    assert!(matches!(
        solver.solve_trajectory(&flat),
        Err(Error::DegenerateKeypoints { frame: 0, .. })
    ));
    // Streaming reports the frame of a NaN.
    let mut stream = solver.streaming();
    let good = synthetic::embedded_open_to_fist(Hand::Right, 1)
        .unwrap()
        .frames()[0];
    stream.step(&good).unwrap();
    let mut nan = good;
    nan[0][0] = f64::INFINITY;
    assert!(matches!(
        stream.step(&nan),
        Err(Error::NonFinite {
            frame: 1,
            index: 0,
            ..
        })
    ));
    // Wrong joint count.
    let tree = allegro::tree(Hand::Right).unwrap();
    assert!(matches!(
        tree.link_poses(&[0.0; 15]),
        Err(Error::ShapeMismatch { .. })
    ));
    // Unknown link in a mapping, unknown joint name.
    let err = flowhoi_retarget::RobotHand::new(tree.clone(), &[(0, "wrist"), (5, "link_99.0")])
        .unwrap_err();
    assert!(
        matches!(err, Error::UnknownLink { ref name, .. } if name == "link_99.0"),
        "{err}"
    );
    assert!(matches!(
        tree.dof_index("joint_3.0_tip"),
        Err(Error::UnknownJoint { .. })
    ));
    // Invalid config.
    let cfg = RetargetConfig {
        keypoint_scale: f64::NAN,
        ..RetargetConfig::default()
    };
    assert!(matches!(
        HandRetargeter::new(allegro::right().unwrap(), cfg),
        Err(Error::InvalidConfig {
            field: "keypoint_scale",
            ..
        })
    ));
}

const LINK: &str = r#"<link name="NAME"/>"#;

fn joint(name: &str, parent: &str, child: &str) -> String {
    format!(
        r#"<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>
        <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    )
}

fn robot(links: &[&str], joints: &[String]) -> String {
    let links: String = links.iter().map(|l| LINK.replace("NAME", l)).collect();
    format!(r#"<robot name="r">{links}{}</robot>"#, joints.concat())
}

#[test]
fn malformed_urdfs_get_typed_errors() {
    let missing = robot(&["a", "b"], &[joint("j1", "a", "c")]);
    assert!(matches!(
        KinematicTree::from_urdf_str(&missing, None),
        Err(Error::MissingLink { ref link, .. }) if link == "c"
    ));
    let cycle = robot(&["a", "b"], &[joint("j1", "a", "b"), joint("j2", "b", "a")]);
    assert!(matches!(
        KinematicTree::from_urdf_str(&cycle, None),
        Err(Error::NoRoot)
    ));
    let sub_cycle = robot(
        &["root", "a", "b"],
        &[joint("j1", "a", "b"), joint("j2", "b", "a")],
    );
    assert!(matches!(
        KinematicTree::from_urdf_str(&sub_cycle, None),
        Err(Error::Cycle { .. })
    ));
    let two_parents = robot(
        &["a", "b", "c"],
        &[joint("j1", "a", "c"), joint("j2", "b", "c")],
    );
    assert!(matches!(
        KinematicTree::from_urdf_str(&two_parents, None),
        Err(Error::MultipleParents { .. })
    ));
    let two_roots = robot(&["a", "b", "c"], &[joint("j1", "a", "c")]);
    assert!(matches!(
        KinematicTree::from_urdf_str(&two_roots, None),
        Err(Error::MultipleRoots { .. })
    ));
    assert!(matches!(
        KinematicTree::from_urdf_str("<robot name='x'><link", None),
        Err(Error::UrdfParse { .. })
    ));
    let floating = r#"<robot name="r"><link name="a"/><link name="b"/>
        <joint name="f" type="floating"><parent link="a"/><child link="b"/></joint></robot>"#;
    assert!(matches!(
        KinematicTree::from_urdf_str(floating, None),
        Err(Error::UnsupportedJoint { .. })
    ));
    let mesh = r#"<robot name="r"><link name="a"><visual><geometry>
        <mesh filename="package://pkg/m.obj"/></geometry></visual></link></robot>"#;
    let tree = KinematicTree::from_urdf_str(mesh, None).unwrap();
    assert!(matches!(
        tree.visual_meshes(0),
        Err(Error::UnresolvedMesh { .. })
    ));
}

#[test]
fn panda_ik_recovers_reachable_poses_within_limits() {
    let tool = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 0.02),
        UnitQuaternion::from_euler_angles(0.0, 0.0, -std::f64::consts::FRAC_PI_4),
    );
    let ik = ArmIk::panda(tool, ArmConfig::default()).unwrap();
    let limits = ik.tree().limits();
    let home = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
    let mut rng = 12345u64;
    let mut next = || {
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (rng >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..20 {
        let q: Vec<f64> = limits
            .iter()
            .zip(home)
            .map(|((lo, hi), h)| (h + 0.8 * (next() - 0.5)).clamp(*lo, *hi))
            .collect();
        let target = ik.forward(&q).unwrap();
        let sol = ik.solve(&target, &home).unwrap();
        assert!(sol.converged, "{sol:?}");
        assert!(sol.position_error < 1e-5 && sol.rotation_error < 1e-4);
        assert!(
            sol.q
                .iter()
                .zip(&limits)
                .all(|(v, (lo, hi))| v >= lo && v <= hi)
        );
    }
    // A trajectory of wrist poses, warm-started.
    let targets: Vec<Isometry3<f64>> = (0..30)
        .map(|t| {
            let s = t as f64 / 29.0;
            let q: Vec<f64> = home
                .iter()
                .enumerate()
                .map(|(d, h)| h + 0.3 * (s * 3.0 + d as f64).sin() * s)
                .collect();
            ik.forward(&q).unwrap()
        })
        .collect();
    let sols = ik.solve_trajectory(&targets, &home).unwrap();
    assert!(sols.iter().all(|s| s.converged));
    // Unreachable target: reported as not converged, limits still held.
    let far = Isometry3::translation(3.0, 0.0, 0.5);
    let sol = ik.solve(&far, &home).unwrap();
    assert!(!sol.converged && sol.position_error > 1.0);
    assert!(
        sol.q
            .iter()
            .zip(&limits)
            .all(|(v, (lo, hi))| v >= lo && v <= hi)
    );
    let nan = Isometry3::translation(f64::NAN, 0.0, 0.0);
    assert!(matches!(
        ik.solve(&nan, &home),
        Err(Error::NonFinite { .. })
    ));
}

#[test]
fn the_allegro_tree_keeps_its_collision_geometry_inertials_and_effort_limits() {
    use flowhoi_retarget::tree::CollisionShape;
    for side in [Hand::Right, Hand::Left] {
        let tree = allegro::tree(side).unwrap();
        let mut boxes = 0;
        let mut meshes = 0;
        let mut mass = 0.0;
        for link in 0..tree.num_links() {
            for c in tree.collisions(link).unwrap() {
                match c.shape {
                    CollisionShape::Box { size } => {
                        assert!(size.iter().all(|&s| s > 0.0 && s < 0.2));
                        boxes += 1;
                    }
                    CollisionShape::Mesh { path, .. } => {
                        assert!(path.is_file(), "{}", path.display());
                        meshes += 1;
                    }
                    other => panic!("unexpected {other:?}"),
                }
            }
            if let Some(i) = tree.inertial(link).unwrap() {
                assert!(i.inertia.symmetric_eigenvalues().iter().all(|&e| e > 0.0));
                mass += i.mass;
            }
        }
        // 19 boxes (3 on the palm, 16 on the finger links) and the four fingertip meshes;
        // the <mass> values of the URDF sum to 0.9735 kg.
        assert_eq!((boxes, meshes), (19, 4));
        assert!((mass - 0.9735).abs() < 1e-9, "{mass}");
        assert!(
            tree.joints()
                .iter()
                .filter(|j| j.dof.is_some())
                .all(|j| j.effort == 10.0 && (j.velocity - 3.0).abs() < 0.2)
        );
    }
    // Bad sizes and masses are refused, naming the link.
    let urdf = |geometry: &str, mass: &str| {
        format!(
            r#"<robot name="r"><link name="base"><inertial><mass value="{mass}"/>
               <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
               <collision><geometry>{geometry}</geometry></collision></link></robot>"#
        )
    };
    let e =
        KinematicTree::from_urdf_str(&urdf(r#"<box size="0.1 -1 0.1"/>"#, "1"), None).unwrap_err();
    assert!(
        e.to_string().contains("`base`") && e.to_string().contains("box size"),
        "{e}"
    );
    let e = KinematicTree::from_urdf_str(&urdf(r#"<sphere radius="0"/>"#, "1"), None).unwrap_err();
    assert!(e.to_string().contains("sphere radius"), "{e}");
    let e =
        KinematicTree::from_urdf_str(&urdf(r#"<sphere radius="0.1"/>"#, "-2"), None).unwrap_err();
    assert!(e.to_string().contains("inertial"), "{e}");
    let t =
        KinematicTree::from_urdf_str(&urdf(r#"<cylinder radius="0.1" length="0.2"/>"#, "1"), None)
            .unwrap();
    assert_eq!(
        t.collisions(0).unwrap()[0].shape,
        CollisionShape::Cylinder {
            radius: 0.1,
            length: 0.2
        }
    );
    assert!(t.collisions(5).is_err());
}
