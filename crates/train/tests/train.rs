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
        let mut t = Trainer::new(c, s, &Device::default()).unwrap();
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
