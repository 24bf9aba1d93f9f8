//! The contact objective: gradients against central differences, invariance to a rigid motion
//! of the scene, what refinement changes, and bad input.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use flowhoi_contact::{ContactConfig, ContactObjective, Error, refine};
use flowhoi_hoi_repr::mesh::{ObjectMesh, unit_cube};
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::rotation::{rot6d_from_rotmat, rotmat_from_axis_angle};
use flowhoi_hoi_repr::{Field, FrameLayout, Hand, HoiSequence};
use flowhoi_mano::{HandModels, HandParams, HandPose};
use nalgebra::{Matrix3, Vector3};

const T: usize = 40;
const TG: usize = 20;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / ((1u64 << 53) as f64) * 2.0 - 1.0
    }
}

fn cube(side: f32) -> ObjectMesh {
    let (v, f) = unit_cube();
    ObjectMesh::new(v.into_iter().map(|p| p * side).collect(), f).unwrap()
}

fn cfg() -> ContactConfig {
    ContactConfig {
        grasp_frame: TG,
        ..ContactConfig::default()
    }
}

/// A right hand whose middle fingertip rests 5 mm inside the top of an 8 cm cube at the grasp
/// frame; the cube then rises 4 mm per frame while the hand follows it with a 2 mm/frame
/// drift; noise on every channel. The left hand is half a metre away.
fn scene(seed: u64) -> HoiSequence {
    scene_with(seed, 0.0, 0.0, 0.0)
}

/// [`scene`], the object tilted by `tilt` rad about x (so that its lowest point is one vertex),
/// and sunk by `sink` metres below where it rests at frame 0 in frames 5..11; the hand raised
/// by `hover` metres.
fn scene_with(seed: u64, tilt: f32, sink: f32, hover: f32) -> HoiSequence {
    let hands = HandModels::embedded();
    let right = hands.get(Hand::Right);
    let pca: Vec<f32> = (0..24).map(|k| 0.3 * ((k as f32) * 0.7).sin()).collect();
    let rot = rotmat_from_axis_angle(&Vector3::new(0.2, 2.6, 0.1));
    let params = HandParams::new(HandPose::Pca(pca.clone()))
        .flat_hand_mean(true)
        .global_orient(flowhoi_hoi_repr::rotation::axis_angle_from_rotmat(&rot))
        .transl(-right.rest_wrist());
    let out = right.forward(&params).unwrap();
    // Wrist at the origin: move it so the middle tip (OpenPose 12) is at (0, 0, 0.035).
    let tip = out.joints21[12].coords - out.joints[0].coords;
    let w0 = Vector3::new(0.0, 0.0, 0.035 + hover) - tip;
    let mut rng = Lcg(seed);
    let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, T).unwrap();
    for t in 0..T {
        let lift = if t > TG { 0.004 * (t - TG) as f32 } else { 0.0 };
        let drift = if t > TG { 0.002 * (t - TG) as f32 } else { 0.0 };
        let n = |rng: &mut Lcg, s: f32| s * rng.next() as f32;
        let mut f = seq.frame_mut(t).unwrap();
        let wrist = w0 + Vector3::new(drift + n(&mut rng, 0.002), n(&mut rng, 0.002), lift);
        f.set_wrist_position(Hand::Right, wrist);
        let wobble = rotmat_from_axis_angle(&Vector3::new(
            n(&mut rng, 0.02),
            n(&mut rng, 0.02),
            n(&mut rng, 0.02),
        ));
        f.set_orientation_6d(Hand::Right, &rot6d_from_rotmat(&(wobble * rot)));
        let p: Vec<f32> = pca.iter().map(|&c| c + n(&mut rng, 0.05)).collect();
        f.set_pose_pca(Hand::Right, &p).unwrap();
        f.set_wrist_position(Hand::Left, Vector3::new(0.5, 0.5, 0.0));
        f.set_orientation_6d(Hand::Left, &rot6d_from_rotmat(&Matrix3::identity()));
        let orot = rotmat_from_axis_angle(&Vector3::new(tilt, 0.0, n(&mut rng, 0.02)));
        // Above where it rests at frame 0 (the support term's floor), except where sunk.
        let up = if t == 0 {
            0.0
        } else {
            0.0005 + n(&mut rng, 0.0004)
        };
        let down = if (5..11).contains(&t) { sink } else { 0.0 };
        f.set_object_pose(&ObjectPose::from_column_rotation(
            &orot,
            Vector3::new(n(&mut rng, 0.001), 0.0, lift + up - down),
        ))
        .unwrap();
    }
    seq
}

fn channels(seq: &HoiSequence) -> Vec<f64> {
    seq.as_slice().iter().map(|&x| f64::from(x)).collect()
}

#[test]
fn the_plan_finds_the_holding_hand_its_fingers_and_the_held_frames() {
    let hands = HandModels::embedded();
    let mesh = cube(0.08);
    let seq = scene(1);
    let obj = ContactObjective::new(&seq, &hands, &mesh, &cfg()).unwrap();
    let plan = obj.plan();
    assert_eq!(plan.hands, vec![Hand::Right]);
    assert!(
        plan.fingers[0].contains(&0),
        "the thumb: {:?}",
        plan.fingers
    );
    assert!(plan.fingers[0].len() >= 2);
    assert_eq!(plan.held, TG..=T - 1);
    assert_eq!(plan.contact, TG - 5..=T - 1);
}

/// Directional derivatives of the objective along random directions and along each field,
/// against central differences (f64 channels, h = 1e-7: the objective has kinks where a
/// contact pad's nearest probe or a deep probe's nearest face changes, and a small step keeps
/// a random case off them).
#[test]
fn the_gradient_matches_central_differences() {
    let hands = HandModels::embedded();
    let mesh = cube(0.08);
    // Seed 4: the hand 1.2 cm up, every fingertip more than the tip term's 2.5 mm off.
    for seed in [1, 2, 3, 4] {
        let hover = if seed == 4 { 0.012 } else { 0.0 };
        let seq = scene_with(seed, 0.0, 0.0, hover);
        let obj = ContactObjective::new(&seq, &hands, &mesh, &cfg()).unwrap();
        let x = channels(&seq);
        let e = obj.evaluate_channels(&x).unwrap();
        let t = e.terms;
        if seed == 4 {
            assert!(t.tip > 0.0 && t.contact > 0.0, "{t:?}");
        } else {
            assert!(
                t.penetration > 0.0 && t.contact > 0.0 && t.carry > 0.0,
                "{t:?}"
            );
        }
        assert!(
            t.transition > 0.0 && t.smoothness > 0.0 && t.data == 0.0,
            "{t:?}"
        );
        let layout = seq.layout();
        let mut rng = Lcg(seed * 77);
        // Frame 0 stays: its object rests exactly on the support term's floor, where the
        // one-sided penalty is C¹ but not C², so central differences there are O(h) off.
        let mut dirs: Vec<Vec<f64>> = (0..4)
            .map(|_| {
                (0..x.len())
                    .map(|i| if i < 117 { 0.0 } else { rng.next() })
                    .collect()
            })
            .collect();
        for field in [
            Field::WristPosition(Hand::Right),
            Field::Orientation(Hand::Right),
            Field::PosePca(Hand::Right),
            Field::ObjectTranslation,
            Field::ObjectRotation,
        ] {
            let rg = layout.range(field).unwrap();
            let mut d = vec![0.0; x.len()];
            for f in 1..T {
                for k in rg.clone() {
                    d[f * 117 + k] = rng.next();
                }
            }
            dirs.push(d);
        }
        let h = 1e-7;
        for (i, d) in dirs.iter().enumerate() {
            let at = |s: f64| {
                let y: Vec<f64> = x.iter().zip(d).map(|(a, b)| a + s * h * b).collect();
                obj.evaluate_channels(&y).unwrap().terms.total()
            };
            let fd = (at(1.0) - at(-1.0)) / (2.0 * h);
            let an: f64 = e.gradient.iter().zip(d).map(|(g, b)| g * b).sum();
            let rel = (fd - an).abs() / an.abs().max(1e-12);
            assert!(
                rel < 1e-4,
                "seed {seed} direction {i}: fd {fd} analytic {an} ({rel:.1e})"
            );
        }
    }
}

/// The support term (a tilted object, so its lowest point is a single vertex, sunk below its
/// resting height in six frames (5..11)): gradient against central differences, and refinement leaves
/// no frame below the floor.
#[test]
fn the_support_term_has_the_right_gradient_and_refinement_keeps_the_floor() {
    let hands = HandModels::embedded();
    let mesh = cube(0.08);
    let seq = scene_with(9, 0.3, 0.004, 0.0);
    let obj = ContactObjective::new(&seq, &hands, &mesh, &cfg()).unwrap();
    let x = channels(&seq);
    let e = obj.evaluate_channels(&x).unwrap();
    assert!(e.terms.support > 0.0);
    let mut rng = Lcg(99);
    let rg = seq.layout().range(Field::ObjectTranslation).unwrap();
    let rr = seq.layout().range(Field::ObjectRotation).unwrap();
    let mut d = vec![0.0; x.len()];
    for t in 3..13 {
        for k in rg.clone().chain(rr.clone()) {
            d[t * 117 + k] = rng.next();
        }
    }
    let h = 1e-6;
    let at = |s: f64| {
        let y: Vec<f64> = x.iter().zip(&d).map(|(a, b)| a + s * h * b).collect();
        obj.evaluate_channels(&y).unwrap().terms.support
    };
    let fd = (at(1.0) - at(-1.0)) / (2.0 * h);
    let an_full: f64 = e.gradient.iter().zip(&d).map(|(g, b)| g * b).sum();
    let total = |s: f64| {
        let y: Vec<f64> = x.iter().zip(&d).map(|(a, b)| a + s * h * b).collect();
        obj.evaluate_channels(&y).unwrap().terms.total()
    };
    let fd_full = (total(1.0) - total(-1.0)) / (2.0 * h);
    assert!(
        fd.abs() > 1e-3,
        "the direction moves the support term: {fd}"
    );
    assert!(
        (fd_full - an_full).abs() < 1e-4 * an_full.abs(),
        "{fd_full} vs {an_full}"
    );
    let (out, _) = refine(&seq, &hands, &mesh, &cfg()).unwrap();
    let floor = lowest(&mesh, &seq, 0);
    for t in 0..T {
        assert!(lowest(&mesh, &out, t) >= floor, "frame {t}");
    }
}

fn lowest(mesh: &ObjectMesh, seq: &HoiSequence, t: usize) -> f32 {
    let p = seq.frame(t).unwrap().object_pose().unwrap();
    mesh.vertices()
        .iter()
        .map(|v| p.transform_point(v).z)
        .fold(f32::INFINITY, f32::min)
}

#[test]
fn the_objective_is_invariant_to_a_rigid_motion_of_the_scene() {
    let hands = HandModels::embedded();
    let mesh = cube(0.08);
    let seq = scene(4);
    let g = rotmat_from_axis_angle(&Vector3::new(0.7, -0.4, 1.9));
    let shift = Vector3::new(0.3, -1.2, 0.8);
    let mut moved = seq.clone();
    for t in 0..T {
        let v = seq.frame(t).unwrap();
        let mut f = moved.frame_mut(t).unwrap();
        for h in Hand::BOTH {
            f.set_wrist_position(h, g * v.wrist_position(h) + shift);
            f.set_orientation_6d(h, &rot6d_from_rotmat(&(g * v.orientation(h))));
        }
        let p = v.object_pose().unwrap();
        f.set_object_pose(&ObjectPose::from_column_rotation(
            &(g * p.world_r_obj()),
            g * p.world_t_obj() + shift,
        ))
        .unwrap();
    }
    let base = cfg();
    let up = g.cast::<f64>() * Vector3::new(0.0, 0.0, 1.0);
    let rotated = ContactConfig {
        up: [up.x, up.y, up.z],
        ..base.clone()
    };
    let a = ContactObjective::new(&seq, &hands, &mesh, &base).unwrap();
    let b = ContactObjective::new(&moved, &hands, &mesh, &rotated).unwrap();
    assert_eq!(a.plan(), b.plan());
    let (ea, eb) = (
        a.evaluate(&seq).unwrap().terms,
        b.evaluate(&moved).unwrap().terms,
    );
    // The moved scene is stored in f32: the objective agrees to that rounding.
    let rel = (ea.total() - eb.total()).abs() / ea.total();
    assert!(rel < 1e-4, "{ea:?} vs {eb:?}");
    // Against itself the data term is zero; the other terms are positive.
    assert!(ea.penetration > 0.0 && ea.carry > 0.0);
}

#[test]
fn refinement_lowers_every_contact_term_and_keeps_the_keyframes() {
    let hands = HandModels::embedded();
    let mesh = cube(0.08);
    let seq = scene(5);
    let (out, report) = refine(&seq, &hands, &mesh, &cfg()).unwrap();
    assert!(report.refined);
    let (b, a) = (report.before, report.after);
    assert!(a.total() < 0.5 * b.total(), "{b:?} → {a:?}");
    assert!(a.penetration < b.penetration && a.carry < b.carry && a.contact < b.contact);
    eprintln!("{report:?}");
    // One cost per accepted step, each lower than the one before.
    let h = &report.cost_history;
    assert_eq!(h.len(), report.iterations + 1);
    assert!(h.windows(2).all(|w| w[1] < w[0]), "{h:?}");
    // A coarse tolerance stops it early, after the first step that gains less than that
    // share of the starting cost; the path up to there is the same.
    let tol = 0.05;
    let coarse = ContactConfig {
        tolerance: tol,
        ..cfg()
    };
    let (_, early) = refine(&seq, &hands, &mesh, &coarse).unwrap();
    let e = &early.cost_history;
    assert!(early.iterations < report.iterations, "{e:?} vs {h:?}");
    assert_eq!(early.stop, "decrease below the tolerance");
    assert_eq!(e[..], h[..e.len()]);
    assert!(e[e.len() - 2] - e[e.len() - 1] <= tol * e[0]);
    assert!(e.windows(2).rev().skip(1).all(|w| w[0] - w[1] > tol * e[0]));
    // With no tolerance it runs at least as long, and ends no higher.
    let full = ContactConfig {
        tolerance: 0.0,
        ..cfg()
    };
    let (_, all) = refine(&seq, &hands, &mesh, &full).unwrap();
    assert!(all.iterations >= report.iterations);
    assert!(all.after.total() <= report.after.total() + 1e-12);
    // By default frame 0 stays bit for bit; so does the grasp keyframe's object (its
    // hands move, below).
    assert_eq!(
        seq.frame(0).unwrap().as_slice(),
        out.frame(0).unwrap().as_slice()
    );
    assert!(out.as_slice().iter().all(|x| x.is_finite()));
    // Deterministic.
    let (again, _) = refine(&seq, &hands, &mesh, &cfg()).unwrap();
    assert_eq!(again.as_slice(), out.as_slice());
    // The freed grasp keyframe moves (its tip is 5 mm inside); fixed, it stays bit for bit.
    let kept = ContactConfig {
        free_grasp_frame: false,
        ..cfg()
    };
    let (fixed, held) = refine(&seq, &hands, &mesh, &kept).unwrap();
    for t in [0, TG] {
        assert_eq!(
            seq.frame(t).unwrap().as_slice(),
            fixed.frame(t).unwrap().as_slice()
        );
    }
    assert_ne!(
        seq.frame(TG).unwrap().as_slice(),
        out.frame(TG).unwrap().as_slice()
    );
    // Its hands move; the given object pose stays bit for bit.
    let o = seq.layout().range(Field::ObjectTranslation).unwrap().start;
    assert_eq!(
        seq.frame(TG).unwrap().as_slice()[o..o + 9],
        out.frame(TG).unwrap().as_slice()[o..o + 9]
    );
    // The grasp keyframe's tip 5 mm inside is what only the freed refinement can remove.
    assert!(
        report.after.penetration < 0.8 * held.after.penetration,
        "{:?} vs {:?}",
        report.after,
        held.after
    );
    // The left hand, which holds nothing, is untouched.
    let l = seq
        .layout()
        .range(Field::WristPosition(Hand::Left))
        .unwrap();
    for t in 0..T {
        assert_eq!(
            seq.frame(t).unwrap().as_slice()[l.clone()],
            out.frame(t).unwrap().as_slice()[l.clone()]
        );
    }
}

#[test]
fn bad_input_is_a_typed_error_or_the_documented_fallback() {
    let hands = HandModels::embedded();
    let mesh = cube(0.08);
    let seq = scene(6);
    // An open mesh: no inside.
    let (v, f) = unit_cube();
    let open = ObjectMesh::new(v, f[..10].to_vec()).unwrap();
    assert!(matches!(
        ContactObjective::new(&seq, &hands, &open, &cfg()),
        Err(Error::Mesh(_))
    ));
    // NaN and negative weights, a zero up axis.
    for bad in [f64::NAN, -1.0] {
        let mut c = cfg();
        c.weights.carry = bad;
        match ContactObjective::new(&seq, &hands, &mesh, &c) {
            Err(Error::Config { field, .. }) => assert_eq!(field, "weights.carry"),
            other => panic!("{other:?}"),
        }
    }
    for bad in [f64::NAN, -1e-3, 1.0] {
        let mut c = cfg();
        c.tolerance = bad;
        assert!(matches!(
            ContactObjective::new(&seq, &hands, &mesh, &c),
            Err(Error::Config {
                field: "tolerance",
                ..
            })
        ));
    }
    let mut c = cfg();
    c.up = [0.0; 3];
    assert!(matches!(
        ContactObjective::new(&seq, &hands, &mesh, &c),
        Err(Error::Config { field: "up", .. })
    ));
    // A sequence shorter than its grasp frame.
    let short = seq.slice_frames(0..TG).unwrap();
    assert!(matches!(
        ContactObjective::new(&short, &hands, &mesh, &cfg()),
        Err(Error::Sequence(_))
    ));
    // NaN channels.
    let mut nan = seq.clone();
    nan.as_mut_slice()[7 * 117 + 40] = f32::NAN;
    assert!(matches!(
        ContactObjective::new(&nan, &hands, &mesh, &cfg()),
        Err(Error::NonFinite { frame: 7, .. })
    ));
    let obj = ContactObjective::new(&seq, &hands, &mesh, &cfg()).unwrap();
    assert!(matches!(
        obj.evaluate(&nan),
        Err(Error::NonFinite { frame: 7, .. })
    ));
    // A grasp-stage (108-D) sequence has no object pose.
    let grasp = seq.to_grasp();
    assert!(matches!(
        ContactObjective::new(&grasp, &hands, &mesh, &cfg()),
        Err(Error::Sequence(_))
    ));
    // No hand holds the object: the sequence comes back unchanged.
    let mut far = seq.clone();
    for t in 0..T {
        far.frame_mut(t)
            .unwrap()
            .set_wrist_position(Hand::Right, Vector3::new(-0.5, 0.5, 0.0));
    }
    let (out, report) = refine(&far, &hands, &mesh, &cfg()).unwrap();
    assert!(!report.refined);
    assert_eq!(out.as_slice(), far.as_slice());
}

/// [`scene`] with a release: from frame `R` on, the cube is back where it was grasped and the
/// hand waits `hover` metres above its grasp pose.
fn released(hover: f32) -> HoiSequence {
    const R: usize = 34;
    let mut seq = scene(1);
    let grasp_object = seq.frame(TG).unwrap().object_pose().unwrap();
    let grasp_wrist = seq.frame(TG).unwrap().wrist_position(Hand::Right);
    for t in R..T {
        let mut f = seq.frame_mut(t).unwrap();
        f.set_object_pose(&grasp_object).unwrap();
        f.set_wrist_position(Hand::Right, grasp_wrist + Vector3::new(0.0, 0.0, hover));
    }
    seq
}

/// A hand that stays near the object after the held frames keeps the fingertip term to the
/// end (`hold_reach`); one that moves away, or any hand with the reach off, does not; the gradient
/// stays exact.
#[test]
fn the_fingertip_term_holds_a_hand_that_never_lets_go() {
    let hands = HandModels::embedded();
    let mesh = cube(0.08);
    let reach = ContactConfig {
        hold_reach: 0.02,
        ..cfg()
    };
    let waiting = released(0.012);
    let no_reach = ContactConfig {
        hold_reach: 0.0,
        ..cfg()
    };
    let off = ContactObjective::new(&waiting, &hands, &mesh, &no_reach).unwrap();
    assert_eq!(off.plan().held, TG..=33, "the release ends the held frames");
    assert_eq!(off.plan().holds_to_end, vec![false]);
    let on = ContactObjective::new(&waiting, &hands, &mesh, &reach).unwrap();
    assert_eq!(on.plan().holds_to_end, vec![true]);
    let x = channels(&waiting);
    let (a, b) = (
        off.evaluate_channels(&x).unwrap(),
        on.evaluate_channels(&x).unwrap(),
    );
    assert!(b.terms.tip > a.terms.tip, "{:?} vs {:?}", a.terms, b.terms);
    // Central differences along the waiting frames' right-hand channels.
    let layout = waiting.layout();
    let mut rng = Lcg(5);
    let mut d = vec![0.0; x.len()];
    for field in [
        Field::WristPosition(Hand::Right),
        Field::PosePca(Hand::Right),
    ] {
        for f in 34..T {
            for k in layout.range(field).unwrap() {
                d[f * 117 + k] = rng.next();
            }
        }
    }
    let h = 1e-7;
    let at = |s: f64| {
        let y: Vec<f64> = x.iter().zip(&d).map(|(a, b)| a + s * h * b).collect();
        on.evaluate_channels(&y).unwrap().terms.total()
    };
    let fd = (at(1.0) - at(-1.0)) / (2.0 * h);
    let an: f64 = b.gradient.iter().zip(&d).map(|(g, v)| g * v).sum();
    assert!(
        (fd - an).abs() / an.abs().max(1e-12) < 1e-4,
        "fd {fd} analytic {an}"
    );
    // Before the contact window the fingertip term does not act, with or without the reach:
    // the hand raised 3 cm in frame 2 changes other terms, not this one.
    let mut early = waiting.clone();
    let w2 = early.frame(2).unwrap().wrist_position(Hand::Right);
    early
        .frame_mut(2)
        .unwrap()
        .set_wrist_position(Hand::Right, w2 + Vector3::new(0.0, 0.0, 0.03));
    let y = channels(&early);
    assert_eq!(off.evaluate_channels(&y).unwrap().terms.tip, a.terms.tip);
    assert_eq!(on.evaluate_channels(&y).unwrap().terms.tip, b.terms.tip);
    // Five centimetres up, the hand has let go.
    let gone = ContactObjective::new(&released(0.05), &hands, &mesh, &reach).unwrap();
    assert_eq!(gone.plan().holds_to_end, vec![false]);
    let bad = ContactConfig {
        hold_reach: f64::NAN,
        ..cfg()
    };
    assert!(matches!(bad.validate(), Err(Error::Config { .. })));
}
