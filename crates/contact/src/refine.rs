//! Refinement after sampling: the projected Levenberg–Marquardt iteration of
//! `flowhoi-retarget` (shared, not copied) on the whole sequence, banded over time.

use std::time::Instant;

use flowhoi_hoi_repr::HoiSequence;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_mano::HandModels;
use flowhoi_retarget::banded::BandedSpd;
use flowhoi_retarget::lm::{self, Damping, HeldStep, Options, Stop};
use serde::Serialize;

use crate::config::ContactConfig;
use crate::error::{Error, Result};
use crate::objective::{ContactObjective, FrameVars, Plan, Rows, TermCosts};

/// What [`refine`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RefineReport {
    /// The plan read from the input.
    pub plan: Plan,
    /// Whether anything was optimised (`false`: no hand holds the object at `t_g`, and the
    /// sequence is returned unchanged: the documented fallback).
    pub refined: bool,
    /// Accepted LM steps.
    pub iterations: usize,
    /// Why the iteration stopped.
    pub stop: &'static str,
    /// The terms before.
    pub before: TermCosts,
    /// The terms after.
    pub after: TermCosts,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Of which: the normal equations' assembly (and the starting point's residuals with
    /// their Jacobians).
    pub seconds_normal_equations: f64,
    /// Of which: residuals with their Jacobians at the trial points (the costs of the steps
    /// tried; an accepted step's rows are reused for the next normal equations).
    pub seconds_trials: f64,
    /// `½‖r‖²` of the frames that move, at the start and after each accepted step.
    pub cost_history: Vec<f64>,
}

struct Lm<'o, 'a> {
    obj: &'o ContactObjective<'a>,
    cur: Vec<FrameVars>,
    trial: Vec<FrameVars>,
    cur_cost: f64,
    trial_cost: f64,
    /// The trial point's rows with their Jacobians: an accepted step's normal equations reuse
    /// them instead of evaluating the same point twice.
    trial_rows: Option<Rows>,
    cur_rows: Option<Rows>,
    fixed_frames: Vec<bool>,
    /// A frame whose object pose is held while its hands move (the freed grasp keyframe).
    object_kept: Option<usize>,
    error: Option<Error>,
    normal_seconds: f64,
    trial_seconds: f64,
    history: Vec<f64>,
}

fn half_sum_sq(r: &[f64]) -> f64 {
    0.5 * r.iter().map(|x| x * x).sum::<f64>()
}

impl lm::Problem for Lm<'_, '_> {
    type Matrix = BandedSpd;

    fn dim(&self) -> usize {
        self.cur.len() * self.obj.nv
    }

    fn cost(&self) -> f64 {
        self.cur_cost
    }

    fn new_matrix(&self) -> BandedSpd {
        // Jerk rows couple four consecutive frames.
        BandedSpd::zeros(
            self.dim(),
            (4 * self.obj.nv - 1).min(self.dim().saturating_sub(1)),
        )
    }

    fn normal_equations(&mut self, h: &mut BandedSpd, g: &mut [f64]) {
        let start = Instant::now();
        self.assemble(h, g);
        self.normal_seconds += start.elapsed().as_secs_f64();
    }

    fn held(&self, i: usize, _gi: f64) -> bool {
        let t = i / self.obj.nv;
        self.fixed_frames[t]
            || (self.object_kept == Some(t) && i % self.obj.nv >= self.obj.obj_offset())
    }

    fn satisfied(&self, free_gradient: f64) -> bool {
        self.error.is_some() || free_gradient < 1e-12
    }

    fn try_step(&mut self, step: &[f64]) -> f64 {
        let start = Instant::now();
        self.obj.retract(&self.cur, step, &mut self.trial);
        (self.trial_cost, self.trial_rows) =
            match self.obj.rows(&self.trial, true, &self.fixed_frames) {
                Ok(r) => (half_sum_sq(&r.r), Some(r)),
                Err(_) => (f64::INFINITY, None),
            };
        self.trial_seconds += start.elapsed().as_secs_f64();
        self.trial_cost
    }

    fn accept(&mut self) {
        std::mem::swap(&mut self.cur, &mut self.trial);
        self.cur_cost = self.trial_cost;
        self.cur_rows = self.trial_rows.take();
        self.history.push(self.cur_cost);
    }
}

impl Lm<'_, '_> {
    fn assemble(&mut self, h: &mut BandedSpd, g: &mut [f64]) {
        h.clear();
        g.iter_mut().for_each(|x| *x = 0.0);
        let rows = match self.cur_rows.take() {
            Some(r) => r,
            None => match self.obj.rows(&self.cur, true, &self.fixed_frames) {
                Ok(r) => r,
                Err(e) => {
                    self.error = Some(e);
                    return;
                }
            },
        };
        for (i, &r) in rows.r.iter().enumerate() {
            let e = rows.row(i);
            for (a, &(ca, va)) in e.iter().enumerate() {
                g[ca] += va * r;
                for &(cb, vb) in &e[..=a] {
                    h.add(ca, cb, va * vb);
                }
            }
        }
    }
}

/// Refines `seq` on the contact objective built from it ([`ContactObjective::new`]): the
/// holding hands' wrists, orientations and PCA coefficients and the object pose of every frame
/// are the variables, except frame 0 and the object's pose at `t_g`, which stay bit for bit
/// (with [`ContactConfig::free_grasp_frame`] off, all of `t_g` does; with
/// [`ContactConfig::fix_keyframes`] off, nothing is held).
///
/// # Errors
/// As [`ContactObjective::new`]; [`Error::NonFinite`] if a refined channel is not finite (it
/// never writes one).
///
/// # Example
/// See the crate's front page.
pub fn refine(
    seq: &HoiSequence,
    models: &HandModels,
    mesh: &ObjectMesh,
    cfg: &ContactConfig,
) -> Result<(HoiSequence, RefineReport)> {
    let start = Instant::now();
    let obj = ContactObjective::new(seq, models, mesh, cfg)?;
    let vars = obj.decode(seq)?;
    let frames = vars.len();
    let mut fixed = vec![false; frames];
    if cfg.fix_keyframes {
        fixed[0] = true;
        fixed[cfg.grasp_frame] = !cfg.free_grasp_frame;
    }
    let object_kept = (cfg.fix_keyframes && cfg.free_grasp_frame).then_some(cfg.grasp_frame);
    let before = obj.rows(&vars, false, &vec![false; frames])?.costs();
    if obj.plan().hands.is_empty() || cfg.iterations == 0 {
        let report = RefineReport {
            plan: obj.plan().clone(),
            refined: false,
            iterations: 0,
            stop: "no hand holds the object at the grasp frame",
            before,
            after: before,
            seconds: start.elapsed().as_secs_f64(),
            seconds_normal_equations: 0.0,
            seconds_trials: 0.0,
            cost_history: Vec::new(),
        };
        return Ok((seq.clone(), report));
    }
    let cost = half_sum_sq(&obj.rows(&vars, false, &fixed)?.r);
    let mut problem = Lm {
        obj: &obj,
        trial: vars.clone(),
        cur: vars,
        cur_cost: cost,
        trial_cost: cost,
        trial_rows: None,
        cur_rows: None,
        fixed_frames: fixed,
        object_kept,
        error: None,
        normal_seconds: 0.0,
        trial_seconds: 0.0,
        history: vec![cost],
    };
    let options = Options {
        initial_damping: 1e-3,
        max_iterations: cfg.iterations,
        damping: Damping::GainRatio,
        held: HeldStep::Zero,
        relative_tolerance: 0.0,
        absolute_tolerance: (cfg.tolerance * cost).max(1e-14),
    };
    let outcome = lm::minimize(&mut problem, &options);
    if let Some(e) = problem.error {
        return Err(e);
    }
    // The support term is a penalty: lift any frame still below the floor onto it (1 µm
    // above, so that rounding to f32 keeps it there).
    if cfg.weights.support > 0.0 {
        for (t, (v, &fixed)) in problem
            .cur
            .iter_mut()
            .zip(&problem.fixed_frames)
            .enumerate()
        {
            let (h, _) = obj.lowest(v);
            if !fixed && object_kept != Some(t) && h < obj.floor {
                v.obj_p += obj.up * (obj.floor - h + 1e-6);
            }
        }
    }
    let out = obj.write(seq, &problem.cur, &problem.fixed_frames, object_kept)?;
    let after = obj.rows(&problem.cur, false, &vec![false; frames])?.costs();
    let report = RefineReport {
        plan: obj.plan().clone(),
        refined: true,
        iterations: outcome.iterations,
        stop: match outcome.stop {
            Stop::Satisfied => "gradient below tolerance",
            Stop::NoDecrease => "no damping lowered the cost",
            Stop::SmallDecrease => "decrease below the tolerance",
            Stop::MaxIterations => "iteration limit",
        },
        before,
        after,
        seconds: start.elapsed().as_secs_f64(),
        seconds_normal_equations: problem.normal_seconds,
        seconds_trials: problem.trial_seconds,
        cost_history: problem.history,
    };
    Ok((out, report))
}
