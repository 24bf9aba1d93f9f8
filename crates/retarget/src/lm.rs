//! The projected Levenberg–Marquardt iteration of both solvers: the arm's dense single-pose IK
//! ([`crate::arm`]) and the hand's banded whole-trajectory retargeting ([`crate::hand`]).
//!
//! Each iteration builds the normal equations `H = JᵀJ`, `g = Jᵀr` at the current point,
//! holds the variables that sit on a bound their gradient pushes against (Bertsekas'
//! projected Newton), damps the diagonal (`H + λ·max(diag H, 10⁻⁹) + 10⁻¹²`), solves for the
//! free variables, projects the step onto the bounds and accepts it if the cost falls, up to
//! twelve tries with growing `λ`. What differs between the two problems is a parameter here,
//! not a second loop: the matrix ([`NormalMatrix`]: dense or banded), the damping schedule
//! ([`Damping`]), what the held variables do ([`HeldStep`]), and when to stop
//! ([`Problem::satisfied`], [`Options`]).

/// The normal-equation matrix of a problem, symmetric positive semi-definite.
pub trait NormalMatrix: Clone {
    /// Entry `(i, i)`.
    fn diagonal(&self, i: usize) -> f64;
    /// Adds `v` to entry `(i, i)`.
    fn add_diagonal(&mut self, i: usize, v: f64);
    /// Removes variable `i` from the system: its row and column zero, its diagonal 1.
    fn fix_variable(&mut self, i: usize);
    /// Factorises in place; false if the matrix is not positive definite.
    fn factorize(&mut self) -> bool;
    /// Solves `A x = b` in place with the factorisation.
    fn solve_in_place(&self, b: &mut [f64]);
    /// `xᵀ A x`, before factorisation.
    fn quad_form(&self, x: &[f64]) -> f64;
}

/// A box-bounded nonlinear least-squares problem `min ½‖r(x)‖²` as the iteration sees it: a
/// current point, and a trial point that a step makes and [`Problem::accept`] keeps.
pub trait Problem {
    /// Its normal-equation matrix.
    type Matrix: NormalMatrix;
    /// The number of variables.
    fn dim(&self) -> usize;
    /// `½‖r‖²` at the current point.
    fn cost(&self) -> f64;
    /// A matrix of the problem's shape, for [`Problem::normal_equations`] to fill.
    fn new_matrix(&self) -> Self::Matrix;
    /// Fills `h = JᵀJ` and `g = Jᵀr` at the current point (`g` has [`Problem::dim`] entries).
    fn normal_equations(&mut self, h: &mut Self::Matrix, g: &mut [f64]);
    /// True if variable `i` sits on a bound that the gradient `gi` pushes it against.
    fn held(&self, i: usize, gi: f64) -> bool;
    /// True if the current point needs no further step, given the largest gradient entry of
    /// the free variables.
    fn satisfied(&self, free_gradient: f64) -> bool;
    /// The cost at the current point moved by `step` and projected onto the bounds, which
    /// becomes the trial point.
    fn try_step(&mut self, step: &[f64]) -> f64;
    /// Makes the trial point the current one.
    fn accept(&mut self);
}

/// How `λ` changes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Damping {
    /// `λ ÷ 3` (at least 10⁻¹²) after an accepted step, `× 5` after a rejected one, `× 10`
    /// after a failed factorisation.
    Fixed,
    /// Nielsen's rule: `λ × max(⅓, 1 − (2ρ − 1)³)` (at least 10⁻¹²) after an accepted step
    /// with gain ratio `ρ`, and `λ × ν` with `ν` doubling after a rejected step or a failed
    /// factorisation (`ν` back to 2 on acceptance).
    GainRatio,
}

/// What a held variable's step is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeldStep {
    /// None: it stays where it is.
    Zero,
    /// The diagonally scaled gradient step `−gᵢ / (max(Hᵢᵢ, 10⁻⁹)·(1 + λ))`, which the
    /// projection puts on its bound.
    ScaledGradient,
}

/// The iteration's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// `λ` at the start.
    pub initial_damping: f64,
    /// Accepted steps at most.
    pub max_iterations: usize,
    /// How `λ` changes.
    pub damping: Damping,
    /// What held variables do.
    pub held: HeldStep,
    /// Stop after an accepted step that lowered the cost by at most this times the new cost
    /// (at least 10⁻³⁰⁰)...
    pub relative_tolerance: f64,
    /// ...or by at most this.
    pub absolute_tolerance: f64,
}

/// Why the iteration stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// [`Problem::satisfied`].
    Satisfied,
    /// No damping gave a lower cost.
    NoDecrease,
    /// An accepted step lowered the cost by no more than the tolerances.
    SmallDecrease,
    /// [`Options::max_iterations`] steps were accepted.
    MaxIterations,
}

/// What the iteration did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Accepted steps.
    pub iterations: usize,
    /// `½‖r‖²` at the start.
    pub initial_cost: f64,
    /// `½‖r‖²` at the end.
    pub final_cost: f64,
    /// Why it stopped.
    pub stop: Stop,
}

/// Tries per iteration before giving up on a decrease.
const TRIES: usize = 12;

/// Runs the projected Levenberg–Marquardt iteration on `problem` from its current point,
/// which it leaves at the best point found.
pub fn minimize<P: Problem>(problem: &mut P, options: &Options) -> Outcome {
    let n = problem.dim();
    let mut cost = problem.cost();
    let initial_cost = cost;
    let mut lambda = options.initial_damping;
    let mut nu = 2.0;
    let mut h = problem.new_matrix();
    let mut g = vec![0.0; n];
    let mut active = vec![false; n];
    let mut step = vec![0.0; n];
    let mut iterations = 0;
    let mut stop = Stop::MaxIterations;
    while iterations < options.max_iterations {
        problem.normal_equations(&mut h, &mut g);
        let mut free_gradient: f64 = 0.0;
        for (i, (a, &gi)) in active.iter_mut().zip(&g).enumerate() {
            *a = problem.held(i, gi);
            if !*a {
                free_gradient = free_gradient.max(gi.abs());
            }
        }
        if problem.satisfied(free_gradient) {
            stop = Stop::Satisfied;
            break;
        }
        let mut new_cost = None;
        for _ in 0..TRIES {
            let mut m = h.clone();
            for i in 0..n {
                m.add_diagonal(i, lambda * h.diagonal(i).max(1e-9) + 1e-12);
            }
            for (i, &held) in active.iter().enumerate() {
                if held {
                    m.fix_variable(i);
                }
            }
            if !m.factorize() {
                match options.damping {
                    Damping::Fixed => lambda *= 10.0,
                    Damping::GainRatio => {
                        lambda *= nu;
                        nu *= 2.0;
                    }
                }
                continue;
            }
            for ((s, &gi), &held) in step.iter_mut().zip(&g).zip(&active) {
                *s = if held { 0.0 } else { -gi };
            }
            m.solve_in_place(&mut step);
            if options.held == HeldStep::ScaledGradient {
                for (i, &held) in active.iter().enumerate() {
                    if held {
                        step[i] = -g[i] / (h.diagonal(i).max(1e-9) * (1.0 + lambda));
                    }
                }
            }
            let c = problem.try_step(&step);
            if c.is_finite() && c < cost {
                match options.damping {
                    Damping::Fixed => lambda = (lambda / 3.0).max(1e-12),
                    Damping::GainRatio => {
                        let predicted = -step.iter().zip(&g).map(|(a, b)| a * b).sum::<f64>()
                            - 0.5 * h.quad_form(&step);
                        let rho = if predicted > 0.0 {
                            (cost - c) / predicted
                        } else {
                            1.0
                        };
                        lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
                        lambda = lambda.max(1e-12);
                        nu = 2.0;
                    }
                }
                new_cost = Some(c);
                break;
            }
            match options.damping {
                Damping::Fixed => lambda *= 5.0,
                Damping::GainRatio => {
                    lambda *= nu;
                    nu *= 2.0;
                }
            }
        }
        let Some(c) = new_cost else {
            stop = Stop::NoDecrease;
            break;
        };
        problem.accept();
        iterations += 1;
        let decrease = cost - c;
        cost = c;
        if decrease <= options.absolute_tolerance
            || decrease <= options.relative_tolerance * cost.max(1e-300)
        {
            stop = Stop::SmallDecrease;
            break;
        }
    }
    Outcome {
        iterations,
        initial_cost,
        final_cost: cost,
        stop,
    }
}

/// A small dense normal-equation matrix (the arm's), factorised by Cholesky.
#[derive(Debug, Clone)]
pub struct Dense {
    /// The matrix.
    pub a: nalgebra::DMatrix<f64>,
    factor: Option<nalgebra::Cholesky<f64, nalgebra::Dyn>>,
}

impl Dense {
    /// An `n × n` zero matrix.
    pub fn zeros(n: usize) -> Self {
        Dense {
            a: nalgebra::DMatrix::zeros(n, n),
            factor: None,
        }
    }
}

impl NormalMatrix for Dense {
    fn diagonal(&self, i: usize) -> f64 {
        self.a[(i, i)]
    }

    fn add_diagonal(&mut self, i: usize, v: f64) {
        self.a[(i, i)] += v;
    }

    fn fix_variable(&mut self, i: usize) {
        self.a.row_mut(i).fill(0.0);
        self.a.column_mut(i).fill(0.0);
        self.a[(i, i)] = 1.0;
    }

    fn factorize(&mut self) -> bool {
        self.factor = self.a.clone().cholesky();
        self.factor.is_some()
    }

    fn solve_in_place(&self, b: &mut [f64]) {
        if let Some(f) = &self.factor {
            let mut x = nalgebra::DVector::from_column_slice(b);
            f.solve_mut(&mut x);
            b.copy_from_slice(x.as_slice());
        }
    }

    fn quad_form(&self, x: &[f64]) -> f64 {
        let x = nalgebra::DVector::from_column_slice(x);
        x.dot(&(&self.a * &x))
    }
}

impl NormalMatrix for crate::banded::BandedSpd {
    fn diagonal(&self, i: usize) -> f64 {
        self.get(i, i)
    }

    fn add_diagonal(&mut self, i: usize, v: f64) {
        self.add(i, i, v);
    }

    fn fix_variable(&mut self, i: usize) {
        crate::banded::BandedSpd::fix_variable(self, i);
    }

    fn factorize(&mut self) -> bool {
        crate::banded::BandedSpd::factorize(self)
    }

    fn solve_in_place(&self, b: &mut [f64]) {
        crate::banded::BandedSpd::solve_in_place(self, b);
    }

    fn quad_form(&self, x: &[f64]) -> f64 {
        crate::banded::BandedSpd::quad_form(self, x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `min ½‖x − c‖²` over `0 ≤ x ≤ 1`: the answer is `c` clamped to the box.
    struct Box3 {
        x: [f64; 3],
        trial: [f64; 3],
        c: [f64; 3],
    }

    impl Problem for Box3 {
        type Matrix = Dense;
        fn dim(&self) -> usize {
            3
        }
        fn cost(&self) -> f64 {
            0.5 * self
                .x
                .iter()
                .zip(&self.c)
                .map(|(x, c)| (x - c).powi(2))
                .sum::<f64>()
        }
        fn new_matrix(&self) -> Dense {
            Dense::zeros(3)
        }
        fn normal_equations(&mut self, h: &mut Dense, g: &mut [f64]) {
            h.a = nalgebra::DMatrix::identity(3, 3);
            for ((g, x), c) in g.iter_mut().zip(&self.x).zip(&self.c) {
                *g = x - c;
            }
        }
        fn held(&self, i: usize, gi: f64) -> bool {
            (self.x[i] <= 0.0 && gi > 0.0) || (self.x[i] >= 1.0 && gi < 0.0)
        }
        fn satisfied(&self, free_gradient: f64) -> bool {
            free_gradient < 1e-12
        }
        fn try_step(&mut self, step: &[f64]) -> f64 {
            for ((t, x), s) in self.trial.iter_mut().zip(&self.x).zip(step) {
                *t = (x + s).clamp(0.0, 1.0);
            }
            0.5 * self
                .trial
                .iter()
                .zip(&self.c)
                .map(|(x, c)| (x - c).powi(2))
                .sum::<f64>()
        }
        fn accept(&mut self) {
            self.x = self.trial;
        }
    }

    #[test]
    fn both_schedules_reach_the_clamped_minimum_of_a_bounded_quadratic() {
        for damping in [Damping::Fixed, Damping::GainRatio] {
            for held in [HeldStep::Zero, HeldStep::ScaledGradient] {
                let mut p = Box3 {
                    x: [0.5; 3],
                    trial: [0.0; 3],
                    c: [-0.4, 0.25, 1.7],
                };
                let options = Options {
                    initial_damping: 1e-3,
                    max_iterations: 50,
                    damping,
                    held,
                    relative_tolerance: 0.0,
                    absolute_tolerance: 0.0,
                };
                let out = minimize(&mut p, &options);
                for (x, want) in p.x.iter().zip([0.0, 0.25, 1.0]) {
                    assert!((x - want).abs() < 1e-6, "{damping:?} {held:?}: {:?}", p.x);
                }
                assert!(out.final_cost < out.initial_cost);
                assert_ne!(out.stop, Stop::MaxIterations, "{out:?}");
            }
        }
    }
}
