//! Finite-difference motion metrics: `np.gradient`-exact derivatives, jerk, final displacement
//! error (paper supplementary Sec. G.4).

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result};

/// `numpy.gradient(values, spacing)` along the only axis, with numpy's defaults
/// (`edge_order = 1`): second-order central differences inside, first-order one-sided
/// differences at both ends.
///
/// # Errors
/// [`Error::LengthMismatch`] for fewer than 2 samples; [`Error::OutOfDomain`] for a
/// non-positive spacing.
///
/// # Example
/// ```
/// let g = flowhoi_metrics::kinematics::gradient(&[1.0, 2.0, 4.0, 7.0, 11.0], 1.0)?;
/// assert_eq!(g, vec![1.0, 1.5, 2.5, 3.5, 4.0]); // what numpy.gradient returns
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn gradient(values: &[f64], spacing: f64) -> Result<Vec<f64>> {
    let n = values.len();
    if n < 2 {
        return Err(Error::LengthMismatch {
            what: "gradient samples".into(),
            expected: 2,
            got: n,
        });
    }
    if !(spacing > 0.0 && spacing.is_finite()) {
        return Err(Error::OutOfDomain {
            what: "spacing",
            value: spacing,
            domain: "(0, inf)",
        });
    }
    let mut g = vec![0.0; n];
    g[0] = (values[1] - values[0]) / spacing;
    g[n - 1] = (values[n - 1] - values[n - 2]) / spacing;
    for i in 1..n - 1 {
        g[i] = (values[i + 1] - values[i - 1]) / (2.0 * spacing);
    }
    Ok(g)
}

/// The `order`-th derivative of a 3-D trajectory, by repeated [`gradient`] per axis.
///
/// # Errors
/// As [`gradient`]; [`Error::NonFinite`] for a NaN sample.
///
/// # Example
/// ```
/// use flowhoi_metrics::kinematics::derivative;
/// use nalgebra::Vector3;
/// let p: Vec<_> = (0..6).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
/// let v = derivative(&p, 0.5, 1)?;
/// assert!(v.iter().all(|d| (d.x - 2.0).abs() < 1e-12)); // 1 unit per 0.5 s
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn derivative(traj: &[Vector3<f64>], dt: f64, order: usize) -> Result<Vec<Vector3<f64>>> {
    if let Some(i) = traj.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(Error::NonFinite {
            what: "trajectory".into(),
            index: i,
        });
    }
    let mut axes: Vec<Vec<f64>> = (0..3)
        .map(|k| traj.iter().map(|p| p[k]).collect())
        .collect();
    for _ in 0..order {
        for a in &mut axes {
            *a = gradient(a, dt)?;
        }
    }
    Ok((0..traj.len())
        .map(|i| Vector3::new(axes[0][i], axes[1][i], axes[2][i]))
        .collect())
}

/// Mean jerk magnitude `mean_t ‖d³p/dt³‖` of a trajectory sampled at `fps`, in units/s³.
///
/// # Errors
/// As [`derivative`]; [`Error::OutOfDomain`] for a non-positive frame rate.
///
/// # Example
/// ```
/// use flowhoi_metrics::kinematics::mean_jerk;
/// use nalgebra::Vector3;
/// // p = t³/6 has jerk 1 everywhere the differences are central enough.
/// let p: Vec<_> = (0..40).map(|i| { let t = i as f64 / 10.0; Vector3::new(t * t * t / 6.0, 0.0, 0.0) }).collect();
/// let j = mean_jerk(&p, 10.0)?;
/// assert!(j > 0.5 && j < 1.5);
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn mean_jerk(traj: &[Vector3<f64>], fps: f64) -> Result<f64> {
    if !(fps > 0.0 && fps.is_finite()) {
        return Err(Error::OutOfDomain {
            what: "fps",
            value: fps,
            domain: "(0, inf)",
        });
    }
    let j = derivative(traj, 1.0 / fps, 3)?;
    Ok(j.iter().map(|v| v.norm()).sum::<f64>() / j.len() as f64)
}

/// Final displacement error of the object: the distance between the generated and the
/// reference object positions at the last frame, in the input's units.
///
/// # Errors
/// [`Error::LengthMismatch`] for empty trajectories.
///
/// # Example
/// ```
/// use nalgebra::Vector3;
/// let a = [Vector3::zeros(), Vector3::new(0.3, 0.0, 0.4)];
/// let b = [Vector3::zeros(), Vector3::zeros()];
/// assert_eq!(flowhoi_metrics::kinematics::final_displacement_error(&a, &b)?, 0.5);
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn final_displacement_error(
    generated: &[Vector3<f64>],
    reference: &[Vector3<f64>],
) -> Result<f64> {
    match (generated.last(), reference.last()) {
        (Some(g), Some(r)) => Ok((g - r).norm()),
        _ => Err(Error::LengthMismatch {
            what: "object trajectory".into(),
            expected: 1,
            got: 0,
        }),
    }
}

/// Mean magnitude of the `order`-th derivative, units/sᵒʳᵈᵉʳ.
fn mean_derivative_norm(traj: &[Vector3<f64>], fps: f64, order: usize) -> Result<f64> {
    if !(fps > 0.0 && fps.is_finite()) {
        return Err(Error::OutOfDomain {
            what: "fps",
            value: fps,
            domain: "(0, inf)",
        });
    }
    let d = derivative(traj, 1.0 / fps, order)?;
    Ok(d.iter().map(|v| v.norm()).sum::<f64>() / d.len() as f64)
}

/// Mean positional acceleration `mean_t ‖d²p/dt²‖` (global: world positions; local: pass
/// root-relative positions, e.g. joints minus the wrist), units/s².
///
/// # Errors
/// As [`mean_jerk`].
///
/// # Example
/// ```
/// use nalgebra::Vector3;
/// // p = t², acceleration 2 (exact for central differences inside).
/// let p: Vec<_> = (0..50).map(|i| { let t = i as f64 / 10.0; Vector3::new(t * t, 0.0, 0.0) }).collect();
/// let a = flowhoi_metrics::kinematics::mean_acceleration(&p, 10.0)?;
/// assert!((a - 2.0).abs() < 0.2);
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn mean_acceleration(traj: &[Vector3<f64>], fps: f64) -> Result<f64> {
    mean_derivative_norm(traj, fps, 2)
}

/// Angular velocity of a rotation sequence, rad/s: `ω_t = log(R_tᵀ R_{t+1}) · fps` in the
/// body frame for `t < T − 1`, the last value repeated (so there are `T` samples).
///
/// # Errors
/// [`Error::LengthMismatch`] for fewer than 2 rotations; [`Error::OutOfDomain`] for a bad fps.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::rotmat_from_axis_angle;
/// use nalgebra::Vector3;
/// let r: Vec<_> = (0..5).map(|i| rotmat_from_axis_angle(&Vector3::new(0.0, 0.0, 0.1 * i as f32))).collect();
/// let w = flowhoi_metrics::kinematics::angular_velocity(&r, 30.0)?;
/// assert!((w[2].z - 3.0).abs() < 1e-4); // 0.1 rad per frame at 30 fps
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn angular_velocity(rotations: &[Matrix3<f32>], fps: f64) -> Result<Vec<Vector3<f64>>> {
    if rotations.len() < 2 {
        return Err(Error::LengthMismatch {
            what: "rotations".into(),
            expected: 2,
            got: rotations.len(),
        });
    }
    if !(fps > 0.0 && fps.is_finite()) {
        return Err(Error::OutOfDomain {
            what: "fps",
            value: fps,
            domain: "(0, inf)",
        });
    }
    let mut w: Vec<Vector3<f64>> = rotations
        .windows(2)
        .map(|p| rotvec(&(p[0].cast::<f64>().transpose() * p[1].cast::<f64>())) * fps)
        .collect();
    if let Some(&last) = w.last() {
        w.push(last);
    }
    Ok(w)
}

/// The rotation vector of the rotation nearest to `m` (the orthogonal polar factor `U Vᵀ` of
/// its SVD, as SciPy's `Rotation.from_matrix` projects a not-quite-orthogonal input), in f64.
/// Float32 rotations are a few 1e-8 off orthogonal; projecting first makes the result
/// independent of how that error is spread.
pub(crate) fn rotvec(m: &Matrix3<f64>) -> Vector3<f64> {
    let svd = m.svd(true, true);
    let r = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => u * v_t,
        _ => *m,
    };
    // Through the quaternion: `Rotation3::scaled_axis` takes `acos((tr − 1) / 2)`, which is
    // NaN when rounding puts the trace of a near-identity rotation just above 3 (identical
    // frames, e.g. a padded sequence); the quaternion's angle is clamped.
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(
        &nalgebra::Rotation3::from_matrix_unchecked(r),
    );
    let v = q.scaled_axis();
    if v.iter().all(|x| x.is_finite()) {
        v
    } else {
        Vector3::zeros()
    }
}

/// Mean angular acceleration (`‖dω/dt‖`, rad/s²) and mean angular jerk (`‖d²ω/dt²‖`, rad/s³)
/// of a rotation sequence (global: world orientations; local: pass orientations relative to
/// the object, `R_objᵀ R_hand`).
///
/// # Errors
/// As [`angular_velocity`].
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::rotmat_from_axis_angle;
/// use nalgebra::Vector3;
/// // Constant spin: no angular acceleration or jerk.
/// let r: Vec<_> = (0..10).map(|i| rotmat_from_axis_angle(&Vector3::new(0.05 * i as f32, 0.0, 0.0))).collect();
/// let (acc, jerk) = flowhoi_metrics::kinematics::angular_acceleration_and_jerk(&r, 20.0)?;
/// assert!(acc < 0.05 && jerk < 1.0);
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn angular_acceleration_and_jerk(rotations: &[Matrix3<f32>], fps: f64) -> Result<(f64, f64)> {
    let w = angular_velocity(rotations, fps)?;
    Ok((
        mean_derivative_norm(&w, fps, 1)?,
        mean_derivative_norm(&w, fps, 2)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_is_exact_for_quadratics_inside() {
        // f = x², h = 0.1: central differences are exact for quadratics.
        let x: Vec<f64> = (0..10).map(|i| i as f64 * 0.1).collect();
        let f: Vec<f64> = x.iter().map(|v| v * v).collect();
        let g = gradient(&f, 0.1).unwrap();
        for i in 1..9 {
            assert!((g[i] - 2.0 * x[i]).abs() < 1e-12);
        }
        // numpy's one-sided edges: (f1 - f0)/h = 0.1, (f9 - f8)/h = 1.7.
        assert!((g[0] - 0.1).abs() < 1e-12 && (g[9] - 1.7).abs() < 1e-12);
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(gradient(&[1.0], 1.0).is_err());
        assert!(gradient(&[1.0, 2.0], 0.0).is_err());
        assert!(
            derivative(
                &[Vector3::new(f64::NAN, 0.0, 0.0), Vector3::zeros()],
                1.0,
                1
            )
            .is_err()
        );
        assert!(mean_jerk(&[Vector3::zeros(); 4], -1.0).is_err());
        assert!(final_displacement_error(&[], &[]).is_err());
    }
}
