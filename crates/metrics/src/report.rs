//! `EvalReport`: per-sequence rows and the aggregate, as JSON or CSV (written atomically).

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::physical::SequencePhysical;

/// The metrics of one generated sequence. Metrics a run does not compute are `None` and are
/// left out of the aggregate (never reported as NaN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceRow {
    /// A name for the sequence (data id, file name).
    pub name: String,
    /// IV, ID, CR, IVU averaged over hands.
    pub physical: Option<SequencePhysical>,
    /// Phy verdict.
    pub phy: Option<bool>,
    /// Where Phy failed, when it was computed: which frames had no joint within its
    /// threshold and how far their nearest joint was.
    #[serde(default)]
    pub phy_misses: Option<PhyMisses>,
    /// Grasp error at the transition frame, metres.
    pub ge_m: Option<f64>,
    /// Final displacement error of the object, metres.
    pub fde_m: Option<f64>,
    /// Mean positional jerk of the hand joints, m/s³.
    pub jerk_m_s3: Option<f64>,
    /// Mean angular jerk of the hand orientations, rad/s³.
    pub angular_jerk_rad_s3: Option<f64>,
    /// Mean global positional acceleration of the wrists, m/s².
    pub acc_global_m_s2: Option<f64>,
    /// Mean local positional acceleration of the joints relative to their wrist, m/s².
    pub acc_local_m_s2: Option<f64>,
    /// Mean global angular acceleration of the wrist orientations, rad/s².
    pub acc_global_rad_s2: Option<f64>,
    /// Mean local angular acceleration of the finger joints' parent-relative rotations,
    /// rad/s² (when they are given).
    pub acc_local_rad_s2: Option<f64>,
    /// Physics simulation of the sequence (`flowhoi-sim`), when run.
    pub sim: Option<SimRow>,
    /// Whether the action classifier behind AR recognised the sequence's action, when run.
    #[serde(default)]
    pub action_correct: Option<bool>,
}

/// The frames that failed a sequence's Phy test (none when it passed on contact; the object
/// below the ground fails it too, which [`PhyMisses::frames_below_ground`] counts).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PhyMisses {
    /// Interaction frames without a joint within the contact threshold, in order.
    pub frames: Vec<usize>,
    /// The signed distance of each such frame's nearest joint, metres.
    pub nearest_m: Vec<f64>,
    /// Frames with the object below the ground plane.
    pub frames_below_ground: usize,
}

impl PhyMisses {
    /// The first frame without contact.
    pub fn first_frame(&self) -> Option<usize> {
        self.frames.first().copied()
    }

    /// The largest gap of a frame without contact (metres): the distance its nearest joint
    /// would have to close.
    pub fn worst_gap_m(&self) -> Option<f64> {
        self.nearest_m.iter().copied().reduce(f64::max)
    }
}

/// The physics-simulation result of one sequence: SR and HT over its trials.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SimRow {
    /// Trials run.
    pub trials: usize,
    /// Successful trials.
    pub successes: usize,
    /// Mean holding time of the successful trials, s (none without a success).
    pub holding_time_s: Option<f64>,
}

impl SimRow {
    /// Successes over trials.
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.trials.max(1) as f64
    }
}

impl SequenceRow {
    /// A row with only a name.
    pub fn new(name: impl Into<String>) -> Self {
        SequenceRow {
            name: name.into(),
            physical: None,
            phy: None,
            phy_misses: None,
            ge_m: None,
            fde_m: None,
            jerk_m_s3: None,
            angular_jerk_rad_s3: None,
            acc_global_m_s2: None,
            acc_local_m_s2: None,
            acc_global_rad_s2: None,
            acc_local_rad_s2: None,
            sim: None,
            action_correct: None,
        }
    }
}

/// Means over the rows that have each metric, plus the set-level metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Aggregate {
    /// Number of rows.
    pub sequences: usize,
    /// Mean IV, cm³.
    pub iv_cm3: Option<f64>,
    /// Mean ID, cm.
    pub id_cm: Option<f64>,
    /// Mean CR.
    pub cr: Option<f64>,
    /// Mean IVU, cm.
    pub ivu_cm: Option<f64>,
    /// Phy: percentage of feasible sequences.
    pub phy_percent: Option<f64>,
    /// Mean GE, metres.
    pub ge_m: Option<f64>,
    /// Mean FDE, metres.
    pub fde_m: Option<f64>,
    /// Mean positional jerk, m/s³.
    pub jerk_m_s3: Option<f64>,
    /// Mean angular jerk, rad/s³.
    pub angular_jerk_rad_s3: Option<f64>,
    /// Mean global positional acceleration, m/s².
    pub acc_global_m_s2: Option<f64>,
    /// Mean local positional acceleration, m/s².
    pub acc_local_m_s2: Option<f64>,
    /// Mean global angular acceleration, rad/s².
    pub acc_global_rad_s2: Option<f64>,
    /// Mean local angular acceleration, rad/s².
    pub acc_local_rad_s2: Option<f64>,
    /// Sample diversity (set-level, given by the caller).
    pub sd: Option<f64>,
    /// Overall diversity (set-level).
    pub od: Option<f64>,
    /// Action-recognition accuracy: the fraction of the rows with
    /// [`SequenceRow::action_correct`] whose action was recognised (set it directly for a
    /// classifier judged elsewhere).
    pub ar: Option<f64>,
    /// Simulation success rate in `[0, 1]` over all trials of the simulated rows.
    pub sr: Option<f64>,
    /// Simulation holding time, s: the mean over all successful trials.
    pub ht_s: Option<f64>,
}

/// A whole evaluation.
///
/// # Example
/// ```
/// use flowhoi_metrics::report::{EvalReport, SequenceRow};
/// let mut a = SequenceRow::new("seq_a");
/// a.fde_m = Some(0.02);
/// a.phy = Some(true);
/// let mut b = SequenceRow::new("seq_b");
/// b.fde_m = Some(0.04);
/// b.phy = Some(false);
/// let report = EvalReport::new(vec![a, b]);
/// assert!((report.aggregate.fde_m.unwrap() - 0.03).abs() < 1e-12);
/// assert_eq!(report.aggregate.phy_percent, Some(50.0));
/// assert!(report.to_csv().starts_with("name,iv_cm3,"));
/// assert!(report.to_json()?.contains("\"seq_b\""));
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Per-sequence rows.
    pub rows: Vec<SequenceRow>,
    /// The aggregate.
    pub aggregate: Aggregate,
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| s / n as f64)
}

const CSV_HEADER: &str = "name,iv_cm3,id_cm,cr,ivu_cm,phy,phy_missed_frames,phy_first_miss,\
phy_worst_gap_m,ge_m,fde_m,jerk_m_s3,angular_jerk_rad_s3,\
acc_global_m_s2,acc_local_m_s2,acc_global_rad_s2,acc_local_rad_s2,sr,ht_s";

/// Pooled SR and HT of the rows that were simulated (the paper's equations: SR over all
/// trials, HT over the successful ones).
fn pooled(rows: &[SequenceRow]) -> (Option<f64>, Option<f64>) {
    let sims: Vec<&SimRow> = rows.iter().filter_map(|r| r.sim.as_ref()).collect();
    let trials: usize = sims.iter().map(|s| s.trials).sum();
    let ok: usize = sims.iter().map(|s| s.successes).sum();
    let sr = (trials > 0).then(|| ok as f64 / trials as f64);
    let held: f64 = sims
        .iter()
        .filter_map(|s| s.holding_time_s.map(|h| h * s.successes as f64))
        .sum();
    let ht = (ok > 0).then(|| held / ok as f64);
    (sr, ht)
}

impl EvalReport {
    /// Aggregates `rows` (set-level SD and OD start empty; set them on `aggregate`).
    pub fn new(rows: Vec<SequenceRow>) -> Self {
        let phys = |g: fn(&SequencePhysical) -> f64| {
            mean(rows.iter().filter_map(|r| r.physical.as_ref().map(g)))
        };
        let opt = |g: fn(&SequenceRow) -> Option<f64>| mean(rows.iter().filter_map(g));
        let aggregate = Aggregate {
            sequences: rows.len(),
            iv_cm3: phys(|p| p.iv_cm3),
            id_cm: phys(|p| p.id_cm),
            cr: phys(|p| p.cr),
            ivu_cm: phys(|p| p.ivu_cm),
            phy_percent: mean(
                rows.iter()
                    .filter_map(|r| r.phy.map(|p| if p { 100.0 } else { 0.0 })),
            ),
            ge_m: opt(|r| r.ge_m),
            fde_m: opt(|r| r.fde_m),
            jerk_m_s3: opt(|r| r.jerk_m_s3),
            angular_jerk_rad_s3: opt(|r| r.angular_jerk_rad_s3),
            acc_global_m_s2: opt(|r| r.acc_global_m_s2),
            acc_local_m_s2: opt(|r| r.acc_local_m_s2),
            acc_global_rad_s2: opt(|r| r.acc_global_rad_s2),
            acc_local_rad_s2: opt(|r| r.acc_local_rad_s2),
            sd: None,
            od: None,
            ar: mean(rows.iter().filter_map(|r| r.action_correct.map(f64::from))),
            sr: None,
            ht_s: None,
        };
        let mut report = EvalReport { rows, aggregate };
        (report.aggregate.sr, report.aggregate.ht_s) = pooled(&report.rows);
        report
    }

    /// Attaches simulation results to the rows of the same name and updates SR and HT.
    /// Returns the names that matched no row.
    pub fn attach_sim(&mut self, sims: impl IntoIterator<Item = (String, SimRow)>) -> Vec<String> {
        let mut unmatched = Vec::new();
        for (name, sim) in sims {
            match self.rows.iter_mut().find(|r| r.name == name) {
                Some(r) => r.sim = Some(sim),
                None => unmatched.push(name),
            }
        }
        (self.aggregate.sr, self.aggregate.ht_s) = pooled(&self.rows);
        unmatched
    }

    /// Records which rows' actions the classifier recognised, by row name, and updates AR.
    /// Returns the names that matched no row.
    pub fn attach_actions(
        &mut self,
        judged: impl IntoIterator<Item = (String, bool)>,
    ) -> Vec<String> {
        let mut unmatched = Vec::new();
        for (name, correct) in judged {
            match self.rows.iter_mut().find(|r| r.name == name) {
                Some(r) => r.action_correct = Some(correct),
                None => unmatched.push(name),
            }
        }
        self.aggregate.ar = mean(
            self.rows
                .iter()
                .filter_map(|r| r.action_correct.map(f64::from)),
        );
        unmatched
    }

    /// The report of the union of `parts` (the reports of the shards of one evaluation, in
    /// shard order): their rows concatenated and the aggregate computed from them as
    /// [`EvalReport::new`] does, so that the shards `0/N .. N-1/N` of an evaluation merge to
    /// the unsharded report, to the bit.
    ///
    /// # Errors
    /// [`Error::Report`] for no parts, a row name in two parts, or a part with set-level SD
    /// or OD (those are not a function of the rows: compute them over the whole set).
    pub fn merge(parts: Vec<EvalReport>) -> Result<Self> {
        let bad = |reason: String| Error::Report {
            what: "merge".into(),
            reason,
        };
        if parts.is_empty() {
            return Err(bad("no reports to merge".into()));
        }
        let mut seen = std::collections::HashSet::new();
        let mut rows = Vec::new();
        for (k, part) in parts.into_iter().enumerate() {
            if part.aggregate.sd.is_some() || part.aggregate.od.is_some() {
                return Err(bad(format!(
                    "report {k} has the set-level SD or OD, which cannot be merged from parts"
                )));
            }
            for row in part.rows {
                if !seen.insert(row.name.clone()) {
                    return Err(bad(format!(
                        "sequence {:?} is in more than one report (report {k} repeats it): \
                         are these shards of one evaluation?",
                        row.name
                    )));
                }
                rows.push(row);
            }
        }
        Ok(EvalReport::new(rows))
    }

    /// Reads a report [`EvalReport::write`] wrote as JSON.
    ///
    /// # Errors
    /// [`Error::Report`] for a file that cannot be read, a CSV report (it leaves out what a
    /// merge needs: trial counts, contact frames), or JSON that is not a report.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bad = |reason: String| Error::Report {
            what: path.display().to_string(),
            reason,
        };
        if path.extension().is_some_and(|e| e == "csv") {
            return Err(bad(
                "a CSV report cannot be read back (it leaves out trial counts and contact \
                 frames); write the reports as .json"
                    .into(),
            ));
        }
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| bad(format!("not an evaluation report: {e}")))
    }

    /// Pretty JSON of rows and aggregate.
    ///
    /// # Errors
    /// Never in practice; serialisation errors are reported as [`Error::OutOfDomain`].
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self).map_err(|_| Error::OutOfDomain {
            what: "report",
            value: 0.0,
            domain: "serialisable values",
        })
    }

    /// CSV: one header line, one line per row; empty cells for metrics not computed.
    pub fn to_csv(&self) -> String {
        let cell = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x}"));
        let mut out = String::from(CSV_HEADER);
        out.push('\n');
        for r in &self.rows {
            let p = r.physical.as_ref();
            let name = if r.name.contains([',', '"', '\n']) {
                format!("\"{}\"", r.name.replace('"', "\"\""))
            } else {
                r.name.clone()
            };
            let cols = [
                name,
                cell(p.map(|p| p.iv_cm3)),
                cell(p.map(|p| p.id_cm)),
                cell(p.map(|p| p.cr)),
                cell(p.map(|p| p.ivu_cm)),
                r.phy.map_or(String::new(), |b| u8::from(b).to_string()),
                r.phy_misses
                    .as_ref()
                    .map_or(String::new(), |m| m.frames.len().to_string()),
                r.phy_misses
                    .as_ref()
                    .and_then(PhyMisses::first_frame)
                    .map_or(String::new(), |t| t.to_string()),
                cell(r.phy_misses.as_ref().and_then(PhyMisses::worst_gap_m)),
                cell(r.ge_m),
                cell(r.fde_m),
                cell(r.jerk_m_s3),
                cell(r.angular_jerk_rad_s3),
                cell(r.acc_global_m_s2),
                cell(r.acc_local_m_s2),
                cell(r.acc_global_rad_s2),
                cell(r.acc_local_rad_s2),
                cell(r.sim.map(|s| s.success_rate())),
                cell(r.sim.and_then(|s| s.holding_time_s)),
            ];
            out.push_str(&cols.join(","));
            out.push('\n');
        }
        out
    }

    /// Writes [`EvalReport::to_json`] or [`EvalReport::to_csv`] (by the extension: `.csv` is CSV,
    /// anything else JSON) atomically.
    ///
    /// # Errors
    /// [`Error::Geometry`] holding the I/O error, which names the path, if it cannot be
    /// written.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let text = if path.extension().is_some_and(|e| e == "csv") {
            self.to_csv()
        } else {
            self.to_json()?
        };
        flowhoi_hoi_repr::npy::atomic_write(path, |f| f.write_all(text.as_bytes()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sr_pools_trials_and_ht_averages_the_successful_ones() {
        let mut r = EvalReport::new(vec![
            SequenceRow::new("a"),
            SequenceRow::new("b"),
            SequenceRow::new("c"),
        ]);
        let unmatched = r.attach_sim([
            (
                "a".to_string(),
                SimRow {
                    trials: 10,
                    successes: 8,
                    holding_time_s: Some(2.0),
                },
            ),
            (
                "b".to_string(),
                SimRow {
                    trials: 10,
                    successes: 2,
                    holding_time_s: Some(1.0),
                },
            ),
            (
                "z".to_string(),
                SimRow {
                    trials: 10,
                    successes: 0,
                    holding_time_s: None,
                },
            ),
        ]);
        assert_eq!(unmatched, vec!["z".to_string()]);
        // 10 of 20 trials; HT = (8 * 2 + 2 * 1) / 10.
        assert_eq!(r.aggregate.sr, Some(0.5));
        assert!((r.aggregate.ht_s.unwrap() - 1.8).abs() < 1e-12);
        let csv = r.to_csv();
        assert!(csv.lines().next().unwrap().ends_with(",sr,ht_s"));
        assert!(csv.lines().nth(1).unwrap().ends_with(",0.8,2"), "{csv}");
        assert!(csv.lines().nth(3).unwrap().ends_with(",,"), "{csv}");
    }

    fn row(k: usize) -> SequenceRow {
        let x = (k as f64 + 1.0) * 0.1 + 1.0 / 3.0;
        let mut r = SequenceRow::new(format!("seq_{k}"));
        r.physical = Some(SequencePhysical {
            iv_cm3: x.powi(3),
            id_cm: x.sqrt(),
            cr: x / 7.0,
            ivu_cm: x.ln(),
            contact_frames: k,
        });
        r.phy = Some(k.is_multiple_of(3));
        r.fde_m = Some(x * std::f64::consts::PI);
        r.jerk_m_s3 = k.is_multiple_of(2).then_some(x.exp());
        r.sim = Some(SimRow {
            trials: 10,
            successes: k % 4,
            holding_time_s: (!k.is_multiple_of(4)).then_some(x / 9.0),
        });
        r.action_correct = Some(k % 5 != 1);
        r
    }

    #[test]
    fn shards_merge_to_the_whole_report_through_json() {
        let whole = EvalReport::new((0..11).map(row).collect());
        assert!(whole.aggregate.ar.is_some() && whole.aggregate.ht_s.is_some());
        let dir = tempfile::tempdir().unwrap();
        let mut parts = Vec::new();
        for (k, range) in [0..4, 4..7, 7..11].into_iter().enumerate() {
            let part = EvalReport::new(whole.rows[range].to_vec());
            let path = dir.path().join(format!("shard_{k}.json"));
            part.write(&path).unwrap();
            parts.push(EvalReport::read(&path).unwrap());
        }
        let merged = EvalReport::merge(parts).unwrap();
        assert_eq!(merged, whole);
        assert_eq!(merged.to_json().unwrap(), whole.to_json().unwrap());
        // The parts' own aggregates differ from the whole's: the merge recomputes it.
        let first = EvalReport::new(whole.rows[0..4].to_vec());
        assert_ne!(first.aggregate.fde_m, whole.aggregate.fde_m);
    }

    #[test]
    fn merge_and_read_refuse_what_they_cannot_do() {
        let a = EvalReport::new(vec![row(0), row(1)]);
        let b = EvalReport::new(vec![row(1)]);
        let e = EvalReport::merge(vec![a.clone(), b])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("\"seq_1\"") && e.contains("more than one"),
            "{e}"
        );
        assert!(EvalReport::merge(Vec::new()).is_err());
        let mut c = EvalReport::new(vec![row(2)]);
        c.aggregate.sd = Some(1.0);
        let e = EvalReport::merge(vec![a.clone(), c])
            .unwrap_err()
            .to_string();
        assert!(e.contains("SD or OD"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("r.csv");
        a.write(&csv).unwrap();
        let e = EvalReport::read(&csv).unwrap_err().to_string();
        assert!(e.contains("CSV") && e.contains("r.csv"), "{e}");
        let junk = dir.path().join("j.json");
        std::fs::write(&junk, "{\"rows\": 3}").unwrap();
        let e = EvalReport::read(&junk).unwrap_err().to_string();
        assert!(e.contains("not an evaluation report"), "{e}");
        let e = EvalReport::read(dir.path().join("missing.json")).unwrap_err();
        assert!(e.to_string().contains("missing.json"), "{e}");
    }

    #[test]
    fn ar_is_the_mean_of_the_judged_rows() {
        let mut r = EvalReport::new(vec![
            SequenceRow::new("a"),
            SequenceRow::new("b"),
            SequenceRow::new("c"),
        ]);
        assert_eq!(r.aggregate.ar, None);
        let unmatched = r.attach_actions([
            ("a".to_string(), true),
            ("c".to_string(), false),
            ("q".to_string(), true),
        ]);
        assert_eq!(unmatched, vec!["q".to_string()]);
        assert_eq!(r.aggregate.ar, Some(0.5));
        assert_eq!(EvalReport::new(r.rows.clone()).aggregate.ar, Some(0.5));
    }

    #[test]
    fn missing_metrics_are_empty_not_nan() {
        let r = EvalReport::new(vec![SequenceRow::new("a,b")]);
        assert_eq!(r.aggregate.iv_cm3, None);
        let csv = r.to_csv();
        assert!(
            csv.lines().nth(1).unwrap().starts_with("\"a,b\",,,"),
            "{csv}"
        );
        assert!(!r.to_json().unwrap().contains("NaN"));
        assert_eq!(r.aggregate.sr, None);
        let dir = tempfile::tempdir().unwrap();
        r.write(dir.path().join("r.csv")).unwrap();
        r.write(dir.path().join("r.json")).unwrap();
        assert!(
            std::fs::read_to_string(dir.path().join("r.json"))
                .unwrap()
                .contains("aggregate")
        );
    }
}
