use burn::tensor::Device;
use flowhoi_data::dataset::Part;
use flowhoi_text::HashedTextEncoder;
use flowhoi_train::Trainer;
use flowhoi_train::config::TmrConfig;
use flowhoi_train::data::TrainSet;

use crate::common::tiny;

fn set(c: &flowhoi_train::TrainConfig) -> TrainSet {
    TrainSet::load(c, Part::Train, &HashedTextEncoder::new(16, 8, 0)).unwrap()
}

#[test]
fn both_stages_learn_on_a_fixed_batch_stream() {
    for stage in ["grasp", "interaction"] {
        let mut c = tiny(stage, 30);
        c.tmr = Some(TmrConfig {
            dim: 32,
            width: None,
            layers: 1,
            heads: 4,
            temperature: 0.7,
            weight: 0.1,
        });
        let s = set(&c);
        let mut t = Trainer::new(c, s, &flowhoi_train::device::host()).unwrap();
        let mut first = Vec::new();
        let mut last = Vec::new();
        for k in 0..30 {
            let st = t.step().unwrap();
            assert!(st.loss.is_finite() && st.grad_norm > 0.0, "{st:?}");
            assert!(st.temperature > 0.0);
            if k < 5 {
                first.push(st.flow_loss);
            }
            if k >= 25 {
                last.push(st.flow_loss);
            }
            if k == 0 {
                eprintln!("{stage}: first step {st:?}");
            }
        }
        let (a, b) = (
            first.iter().sum::<f64>() / 5.0,
            last.iter().sum::<f64>() / 5.0,
        );
        eprintln!("{stage}: flow loss {a:.4} -> {b:.4}");
        assert!(b < 0.8 * a, "{stage}: {a} -> {b}");
    }
}

#[test]
fn the_augmented_classifier_is_not_fooled_by_a_few_degrees_of_object_offset() {
    use flowhoi_data::dataset::Dataset;
    use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;
    use flowhoi_train::classifier::{ClassifierConfig, offset_object, train_classifier};
    let dir = crate::common::dataset();
    let robust = train_classifier(
        dir,
        Some(("random", Part::Train)),
        &ClassifierConfig::default(),
    )
    .unwrap();
    let plain = train_classifier(
        dir,
        Some(("random", Part::Train)),
        &ClassifierConfig::unaugmented(),
    )
    .unwrap();
    let ds = Dataset::open(dir).unwrap();
    let train = ds.load(Some(("random", Part::Train))).unwrap();
    // The training sequences themselves, their objects turned by 6° (a draw the augmentation,
    // seeded 0, did not make).
    let mut rng = LegacyRandomState::new(12345);
    let (mut n, mut plain_ok, mut robust_ok) = (0, 0, 0);
    for s in &train {
        let label = robust.label_index(&s.meta.intent).unwrap();
        assert_eq!(robust.predict(&s.sequence, s.meta.length).unwrap(), label);
        for _ in 0..5 {
            let q = offset_object(&s.sequence, 6.0, 0.0, &mut rng).unwrap();
            n += 1;
            plain_ok += usize::from(plain.predict(&q, s.meta.length).unwrap() == label);
            robust_ok += usize::from(robust.predict(&q, s.meta.length).unwrap() == label);
        }
    }
    eprintln!("offset by up to 6 degrees: plain {plain_ok}/{n}, augmented {robust_ok}/{n}");
    assert!(
        robust_ok as f64 >= 0.95 * n as f64,
        "augmented {robust_ok}/{n}"
    );
    assert!(
        (plain_ok as f64) < 0.8 * n as f64,
        "the unaugmented fit was expected to be fooled: {plain_ok}/{n}"
    );
}

#[test]
fn the_action_classifier_fits_saves_and_loads() {
    use flowhoi_data::dataset::Dataset;
    use flowhoi_metrics::diversity::{ActionClassifier, action_recognition_accuracy};
    use flowhoi_train::classifier::{ClassifierConfig, LogisticActionClassifier, train_classifier};
    let dir = crate::common::dataset();
    let c = train_classifier(
        dir,
        Some(("random", Part::Train)),
        &ClassifierConfig::default(),
    )
    .unwrap();
    let ds = Dataset::open(dir).unwrap();
    let train = ds.load(Some(("random", Part::Train))).unwrap();
    let seqs: Vec<_> = train.iter().map(|s| s.sequence.clone()).collect();
    let labels: Vec<usize> = train
        .iter()
        .map(|s| c.label_index(&s.meta.intent).unwrap())
        .collect();
    let pairs: Vec<_> = seqs.iter().zip(labels.iter().copied()).collect();
    let ar = action_recognition_accuracy(&c, &pairs).unwrap();
    assert!(ar >= 0.9, "training accuracy {ar}");
    let f = tempfile::tempdir().unwrap();
    let p = f.path().join("classifier.json");
    c.save(&p).unwrap();
    let back = LogisticActionClassifier::load(&p).unwrap();
    assert_eq!(back, c);
    assert_eq!(
        back.classify(&seqs[0]).unwrap(),
        c.classify(&seqs[0]).unwrap()
    );
    std::fs::write(&p, "{\"labels\": []}").unwrap();
    assert!(
        LogisticActionClassifier::load(&p)
            .unwrap_err()
            .to_string()
            .contains("classifier.json")
    );
}

fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &p);
        } else {
            std::fs::copy(e.path(), p).unwrap();
        }
    }
}

/// A copy of the finished run `whole` cut back to its step-3 checkpoint, as a run killed
/// after that checkpoint leaves it.
fn cut_at_3(whole: &std::path::Path, to: &std::path::Path) {
    copy_dir(whole, to);
    std::fs::remove_dir_all(to.join("checkpoints/step-00000006")).unwrap();
    std::fs::write(
        to.join("state.json"),
        r#"{"step": 3, "checkpoint": "checkpoints/step-00000003"}"#,
    )
    .unwrap();
}

/// The device-resident trainer resumes exactly from burn's optimizer record, and from the
/// host optimizer's `optim.safetensors` of earlier versions (the same moments by state-dict
/// key): both resumed runs write the uninterrupted run's last checkpoint byte for byte. A
/// record that is not this model's is refused, naming the file.
#[test]
fn runs_resume_exactly_from_burns_record_and_from_the_legacy_state_file() {
    use flowhoi_train::optim::{LEGACY_STATE_FILE, LegacyState, STATE_FILE};
    use flowhoi_train::train;
    let mut c = tiny("interaction", 6);
    c.tmr = Some(TmrConfig {
        dim: 16,
        width: None,
        layers: 1,
        heads: 4,
        temperature: 0.7,
        weight: 0.1,
    });
    c.optim.grad_clip = Some(0.5);
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    train(
        Some(c.clone()),
        &whole,
        false,
        &[flowhoi_train::device::host()],
        |_| {},
    )
    .unwrap();
    let last = |run: &std::path::Path, f: &str| {
        std::fs::read(run.join("checkpoints/step-00000006").join(f)).unwrap()
    };

    // run() prepares batches on a loader thread; step() in a loop gives the same model.
    let mut by_step =
        flowhoi_train::Trainer::new(c.clone(), set(&c), &flowhoi_train::device::host()).unwrap();
    for _ in 0..6 {
        by_step.step().unwrap();
    }
    let dir6 = tempfile::tempdir().unwrap();
    let p = dir6.path().join("w.safetensors");
    by_step.weights().unwrap().write_safetensors(&p).unwrap();
    assert!(std::fs::read(&p).unwrap() == last(&whole, "model.safetensors"));

    let cut = dir.path().join("cut");
    cut_at_3(&whole, &cut);
    let t = train(None, &cut, true, &[flowhoi_train::device::host()], |_| {}).unwrap();
    assert_eq!(t.step, 6);
    for f in ["model.safetensors", STATE_FILE, "model.json"] {
        assert!(
            last(&whole, f) == last(&cut, f),
            "{f} differs after resuming"
        );
    }

    // The same checkpoint as an earlier version wrote it.
    let legacy = dir.path().join("legacy");
    cut_at_3(&whole, &legacy);
    let three = legacy.join("checkpoints/step-00000003");
    let at3 =
        flowhoi_train::Trainer::resume(&legacy, set(&c), &flowhoi_train::device::host()).unwrap();
    let old = LegacyState::from_optimizer(at3.module(), at3.optimizer(), 3).unwrap();
    assert!(
        old.m
            .keys()
            .any(|k| k == "seqTransEncoder.layers.0.self_attn.in_proj_weight")
    );
    assert!(old.m.keys().any(|k| k == "tmr_loss.log_temperature"));
    old.save(&three.join(LEGACY_STATE_FILE)).unwrap();
    std::fs::remove_file(three.join(STATE_FILE)).unwrap();
    train(
        None,
        &legacy,
        true,
        &[flowhoi_train::device::host()],
        |_| {},
    )
    .unwrap();
    assert!(last(&whole, "model.safetensors") == last(&legacy, "model.safetensors"));
    assert!(last(&whole, STATE_FILE) == last(&legacy, STATE_FILE));

    // Another model's record (without the alignment heads) is refused.
    let other = dir.path().join("other");
    let mut plain = c.clone();
    plain.tmr = None;
    train(
        Some(plain),
        &other,
        false,
        &[flowhoi_train::device::host()],
        |_| {},
    )
    .unwrap();
    let foreign = dir.path().join("foreign");
    cut_at_3(&whole, &foreign);
    std::fs::copy(
        other.join("checkpoints/step-00000003").join(STATE_FILE),
        foreign.join("checkpoints/step-00000003").join(STATE_FILE),
    )
    .unwrap();
    let e = train(
        None,
        &foreign,
        true,
        &[flowhoi_train::device::host()],
        |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains(STATE_FILE) && e.contains("another model"), "{e}");
    // And so is a file that is not a record.
    std::fs::write(
        foreign.join("checkpoints/step-00000003").join(STATE_FILE),
        b"nope",
    )
    .unwrap();
    let e = train(
        None,
        &foreign,
        true,
        &[flowhoi_train::device::host()],
        |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains(STATE_FILE), "{e}");
}

/// Several devices are data parallel; the rules are checked before anything is built: no
/// device, a batch the devices do not divide.
#[test]
fn data_parallel_devices_are_checked() {
    let mut c = tiny("grasp", 2);
    let host = flowhoi_train::device::host();
    let err = |devices: &[Device], c: &flowhoi_train::TrainConfig| {
        flowhoi_train::Trainer::new_on(c.clone(), set(c), devices)
            .unwrap_err()
            .to_string()
    };
    assert!(err(&[], &c).contains("no training device"));
    c.batch = 7;
    let e = err(&[host.clone(), host.clone()], &c);
    assert!(e.contains("does not split evenly"), "{e}");
}

/// Two replicas on the CPU (one device, two model copies, two threads): the data-parallel
/// step, its shares, barrier and all-reduce, in every test run.
#[test]
fn two_replicas_on_the_cpu_train_what_one_does() {
    let host = flowhoi_train::device::host();
    two_devices_train_what_one_does(&[host.clone(), host], 1e-5);
}

/// `devices` (two) train what `devices[0]` alone does, up to float reassociation and the two
/// devices' kernels; 5 steps of the interaction stage without TMR (its contrastive loss
/// sees each device's share only, by design), weights within `tol` relative.
fn two_devices_train_what_one_does(devices: &[Device], tol: f64) {
    let c = tiny("interaction", 5);
    let run = |devices: &[Device]| {
        let mut t = flowhoi_train::Trainer::new_on(c.clone(), set(&c), devices).unwrap();
        let mut losses = Vec::new();
        for _ in 0..5 {
            losses.push(t.step().unwrap().loss);
        }
        (t.weights().unwrap(), losses)
    };
    let (one, l1) = run(&devices[..1]);
    let (two, l2) = run(devices);
    for (a, b) in l1.iter().zip(&l2) {
        assert!(
            (a - b).abs() <= tol * a.abs().max(1.0),
            "losses {l1:?} vs {l2:?}"
        );
    }
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (k, a) in one.iter() {
        let b = two.get(k).unwrap();
        for (x, y) in a.data.iter().zip(&b.data) {
            num += (f64::from(*x) - f64::from(*y)).powi(2);
            den += f64::from(*x).powi(2);
        }
    }
    let rel = (num / den).sqrt();
    eprintln!("one vs two devices after 5 steps: {rel:.2e} relative ({devices:?})");
    assert!(rel < tol, "{rel}");
}

/// Data parallel over two CPU backends, flex and ndarray (a build with the `ndarray`
/// feature).
#[cfg(feature = "ndarray")]
#[test]
fn two_cpu_backends_train_what_one_does() {
    #[allow(deprecated)]
    let nd = Device::ndarray();
    two_devices_train_what_one_does(&[flowhoi_train::device::host(), nd], 1e-5);
}

/// Data parallel over two wgpu devices: `FLOWHOI_TEST_WGPU=gpus` (the first two discrete
/// GPUs; scripts/gpu_check.sh sets it where there are two) or `FLOWHOI_TEST_WGPU=lavapipe`
/// (Mesa's CPU Vulkan as wgpu's `Cpu` and default adapter: two devices on one machine without
/// a GPU). Skipped without the variable.
#[cfg(feature = "wgpu")]
#[test]
fn two_wgpu_devices_train_what_one_does() {
    use burn::tensor::DeviceKind;
    let devices = match std::env::var("FLOWHOI_TEST_WGPU").as_deref() {
        Ok("gpus") => vec![
            Device::wgpu(DeviceKind::DiscreteGpu(0)),
            Device::wgpu(DeviceKind::DiscreteGpu(1)),
        ],
        Ok("lavapipe") => vec![
            Device::wgpu(DeviceKind::Cpu),
            Device::wgpu(DeviceKind::DefaultDevice),
        ],
        _ => {
            eprintln!("skipped: set FLOWHOI_TEST_WGPU=gpus (two GPUs) or lavapipe");
            return;
        }
    };
    two_devices_train_what_one_does(&devices, 1e-5);
}
