//! The window solve of [`HandRetargeter`]: the per-frame residual blocks, the smoothness
//! stencils that couple frames, and the projected Levenberg–Marquardt iteration over a window
//! of frames ([`crate::lm`], with banded normal equations).

use nalgebra::{DMatrix, DVector, Isometry3, Translation3, Vector3};

use super::{BOUND_EPS, FrameTargets, HandRetargeter, HandState, SolveReport, StopReason};
use crate::banded::BandedSpd;
use crate::lm;
use crate::so3;

/// Per-frame residual vector and Jacobian.
#[derive(Debug, Clone)]
pub(super) struct FrameBlock {
    pub(super) r: DVector<f64>,
    pub(super) j: DMatrix<f64>,
    /// `Jᵀ J` and `Jᵀ r`, filled when the Jacobian is.
    jtj: DMatrix<f64>,
    jtr: DVector<f64>,
}

impl FrameBlock {
    /// A block of `rows` residuals over `nv` variables, zeroed.
    pub(super) fn zeros(rows: usize, nv: usize) -> Self {
        FrameBlock {
            r: DVector::zeros(rows),
            j: DMatrix::zeros(rows, nv),
            jtj: DMatrix::zeros(nv, nv),
            jtr: DVector::zeros(nv),
        }
    }
}

/// Runs `f(first_index, chunk)` over contiguous chunks of `blocks`, one per core when there
/// are enough blocks, and sums the results in chunk order (deterministic: each block is
/// written by exactly one thread).
fn par_chunks<F>(blocks: &mut [FrameBlock], f: F) -> f64
where
    F: Fn(usize, &mut [FrameBlock]) -> f64 + Sync,
{
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(8);
    if blocks.len() < 32 || threads < 2 {
        return f(0, blocks);
    }
    let chunk = blocks.len().div_ceil(threads);
    std::thread::scope(|scope| {
        let handles: Vec<_> = blocks
            .chunks_mut(chunk)
            .enumerate()
            .map(|(c, part)| {
                let f = &f;
                scope.spawn(move || f(c * chunk, part))
            })
            .collect();
        handles
            .into_iter()
            // A worker's panic is a bug: re-raise it rather than sum a NaN into the cost.
            .map(|h| {
                h.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
            .sum()
    })
}

/// Fills `Jᵀ J` and `Jᵀ r` of every block, over the available cores.
fn normal_blocks(blocks: &mut [FrameBlock]) {
    par_chunks(blocks, |_, part| {
        for b in part {
            b.j.tr_mul_to(&b.r, &mut b.jtr);
            b.j.tr_mul_to(&b.j, &mut b.jtj);
        }
        0.0
    });
}

impl HandRetargeter {
    /// The coupling (smoothness) stencils: `(weight, coefficients, variable range)`.
    fn stencils(&self) -> Vec<(f64, &'static [f64], std::ops::Range<usize>)> {
        const VEL: &[f64] = &[-1.0, 1.0];
        const ACC: &[f64] = &[1.0, -2.0, 1.0];
        let w = &self.config.weights;
        let nv = self.nv;
        [
            (w.root_velocity, VEL, 0..3),
            (w.root_acceleration, ACC, 0..3),
            (w.root_angular_velocity, VEL, 3..6),
            (w.root_angular_acceleration, ACC, 3..6),
            (w.joint_velocity, VEL, 6..nv),
            (w.joint_acceleration, ACC, 6..nv),
        ]
        .into_iter()
        .filter(|(w, _, _)| *w > 0.0)
        .collect()
    }

    /// Value of variable `v` of a frame for the linear stencils; rotations use relative logs.
    fn coupling_residual(&self, states: &[HandState], t: usize, coeffs: &[f64], v: usize) -> f64 {
        let k = coeffs.len();
        let first = t + 1 - k;
        if v < 3 {
            coeffs
                .iter()
                .enumerate()
                .map(|(i, c)| c * states[first + i].base.translation.vector[v])
                .sum()
        } else if v < 6 {
            // ω_s = log(R_s R_{s−1}ᵀ) (world frame); velocity = ω_t, acceleration = ω_t − ω_{t−1}.
            let omega = |s: usize| {
                so3::log(&(states[s].base.rotation * states[s - 1].base.rotation.inverse()))
            };
            let c = v - 3;
            if k == 2 {
                omega(t)[c]
            } else {
                omega(t)[c] - omega(t - 1)[c]
            }
        } else {
            coeffs
                .iter()
                .enumerate()
                .map(|(i, c)| c * states[first + i].q[v - 6])
                .sum()
        }
    }

    fn coupling_cost(&self, states: &[HandState], n_fixed: usize) -> f64 {
        let mut cost = 0.0;
        for (w, coeffs, range) in self.stencils() {
            let k = coeffs.len();
            for t in (k - 1)..states.len() {
                if t < n_fixed {
                    continue;
                }
                for v in range.clone() {
                    let r = w * self.coupling_residual(states, t, coeffs, v);
                    cost += 0.5 * r * r;
                }
            }
        }
        cost
    }

    fn local_cost(
        &self,
        states: &[HandState],
        targets: &[FrameTargets],
        n_fixed: usize,
        blocks: &mut [FrameBlock],
        jacobian: bool,
    ) -> f64 {
        par_chunks(blocks, |first, part| {
            let mut poses = vec![Isometry3::identity(); self.hand.tree.num_links()];
            let mut cost = 0.0;
            for (i, b) in part.iter_mut().enumerate() {
                let t = n_fixed + first + i;
                self.eval_frame(&states[t], &targets[t], &mut poses, b, jacobian);
                cost += 0.5 * b.r.norm_squared();
            }
            cost
        })
    }

    /// Projected Levenberg–Marquardt ([`lm::minimize`]) over frames `n_fixed..` of `states`
    /// (the first `n_fixed` frames are constants that only enter the smoothness terms).
    pub(super) fn solve_window(
        &self,
        states: &mut Vec<HandState>,
        targets: &[FrameTargets],
        n_fixed: usize,
    ) -> SolveReport {
        let nv = self.nv;
        let n_free = states.len() - n_fixed;
        let stencils = self.stencils();
        let order = stencils.iter().map(|s| s.1.len() - 1).max().unwrap_or(0);
        let rows = self.rows();
        let mut blocks = vec![FrameBlock::zeros(rows, nv); n_free];
        let trial_blocks = blocks.clone();
        let cost = self.local_cost(states, targets, n_fixed, &mut blocks, true)
            + self.coupling_cost(states, n_fixed);
        let trial = states.clone();
        let mut problem = WindowProblem {
            solver: self,
            targets,
            n_fixed,
            stencils,
            bandwidth: ((order + 1) * nv - 1).min((n_free * nv).saturating_sub(1)),
            states,
            trial,
            blocks,
            trial_blocks,
            cost,
            trial_cost: cost,
        };
        let options = lm::Options {
            initial_damping: self.config.initial_damping,
            max_iterations: self.config.max_iterations,
            damping: lm::Damping::GainRatio,
            held: lm::HeldStep::ScaledGradient,
            relative_tolerance: self.config.tolerance,
            absolute_tolerance: 0.0,
        };
        let outcome = lm::minimize(&mut problem, &options);
        let stop = match outcome.stop {
            lm::Stop::Satisfied => StopReason::GradientConverged,
            lm::Stop::NoDecrease => StopReason::NoDecrease,
            lm::Stop::SmallDecrease => StopReason::CostConverged,
            lm::Stop::MaxIterations => StopReason::MaxIterations,
        };
        SolveReport {
            iterations: outcome.iterations,
            initial_cost: outcome.initial_cost,
            final_cost: outcome.final_cost,
            stop,
            converged: stop != StopReason::MaxIterations,
        }
    }
}

/// A window of a trajectory solve as a least-squares problem for [`lm::minimize`]: banded
/// normal equations (per-frame blocks plus the smoothness stencils), the joint limits as
/// bounds (the base pose is free), held joints take a scaled gradient step, and it is done when
/// the free variables' gradient vanishes.
struct WindowProblem<'a> {
    solver: &'a HandRetargeter,
    targets: &'a [FrameTargets],
    n_fixed: usize,
    stencils: Vec<(f64, &'static [f64], std::ops::Range<usize>)>,
    bandwidth: usize,
    states: &'a mut Vec<HandState>,
    /// The trial point; its first `n_fixed` frames always equal `states`'.
    trial: Vec<HandState>,
    blocks: Vec<FrameBlock>,
    trial_blocks: Vec<FrameBlock>,
    cost: f64,
    trial_cost: f64,
}

impl lm::Problem for WindowProblem<'_> {
    type Matrix = BandedSpd;

    fn dim(&self) -> usize {
        (self.states.len() - self.n_fixed) * self.solver.nv
    }

    fn cost(&self) -> f64 {
        self.cost
    }

    fn new_matrix(&self) -> BandedSpd {
        BandedSpd::zeros(self.dim(), self.bandwidth)
    }

    fn normal_equations(&mut self, h: &mut BandedSpd, g: &mut [f64]) {
        let (nv, n_fixed) = (self.solver.nv, self.n_fixed);
        let states: &[HandState] = self.states;
        h.clear();
        g.iter_mut().for_each(|v| *v = 0.0);
        normal_blocks(&mut self.blocks);
        for (f, b) in self.blocks.iter().enumerate() {
            let (jtj, jtr) = (&b.jtj, &b.jtr);
            let off = f * nv;
            for rr in 0..nv {
                g[off + rr] += jtr[rr];
                for cc in 0..=rr {
                    h.add(off + rr, off + cc, jtj[(rr, cc)]);
                }
            }
        }
        for (w, coeffs, range) in &self.stencils {
            let k = coeffs.len();
            for t in (k - 1)..states.len() {
                if t < n_fixed {
                    continue;
                }
                let first = t + 1 - k;
                for v in range.clone() {
                    let r = w * self.solver.coupling_residual(states, t, coeffs, v);
                    for (a, ca) in coeffs.iter().enumerate() {
                        let fa = first + a;
                        if fa < n_fixed {
                            continue;
                        }
                        let ia = (fa - n_fixed) * nv + v;
                        g[ia] += w * ca * r;
                        for (b, cb) in coeffs.iter().enumerate().take(a + 1) {
                            let fb = first + b;
                            if fb < n_fixed {
                                continue;
                            }
                            let ib = (fb - n_fixed) * nv + v;
                            h.add(ia, ib, w * w * ca * cb);
                        }
                    }
                }
            }
        }
    }

    fn held(&self, i: usize, gi: f64) -> bool {
        let nv = self.solver.nv;
        let (f, k) = (i / nv, i % nv);
        if k < 6 {
            return false;
        }
        let (lo, hi) = self.solver.limits[k - 6];
        let q = self.states[self.n_fixed + f].q[k - 6];
        (q <= lo + BOUND_EPS && gi > 0.0) || (q >= hi - BOUND_EPS && gi < 0.0)
    }

    fn satisfied(&self, free_gradient: f64) -> bool {
        free_gradient < 1e-14
    }

    fn try_step(&mut self, step: &[f64]) -> f64 {
        let (nv, n_fixed) = (self.solver.nv, self.n_fixed);
        for f in 0..self.states.len() - n_fixed {
            let src = &self.states[n_fixed + f];
            let dst = &mut self.trial[n_fixed + f];
            let d = &step[f * nv..(f + 1) * nv];
            let dp = Vector3::new(d[0], d[1], d[2]);
            let dphi = Vector3::new(d[3], d[4], d[5]);
            dst.base = Isometry3::from_parts(
                Translation3::from(src.base.translation.vector + dp),
                so3::exp(&dphi) * src.base.rotation,
            );
            for (i, (q, &q0)) in dst.q.iter_mut().zip(&src.q).enumerate() {
                let (lo, hi) = self.solver.limits[i];
                *q = (q0 + d[6 + i]).clamp(lo, hi);
            }
        }
        self.trial_cost = self.solver.local_cost(
            &self.trial,
            self.targets,
            n_fixed,
            &mut self.trial_blocks,
            true,
        ) + self.solver.coupling_cost(&self.trial, n_fixed);
        self.trial_cost
    }

    fn accept(&mut self) {
        std::mem::swap(self.states, &mut self.trial);
        // Keep `trial` a copy with the fixed prefix for the next trial.
        for (dst, src) in self.trial.iter_mut().zip(self.states.iter()) {
            dst.clone_from(src);
        }
        std::mem::swap(&mut self.blocks, &mut self.trial_blocks);
        self.cost = self.trial_cost;
    }
}
