//! Matrix functions the analysis needs and nalgebra does not have: the principal logarithm
//! (for the continuous-time equivalent of a sampled model) and balancing (for eigenvalues of
//! badly scaled realisations).

use nalgebra::DMatrix;

use super::LtiError;

/// The principal logarithm of `m`, by inverse scaling and squaring (Higham, *Functions of
/// Matrices*, §11.5): square roots (Denman–Beavers, product form) until m^(1/2^s) is within
/// 0.25 of I in the 1-norm, then 2·atanh((X − I)(X + I)⁻¹) as a series, times 2^s.
///
/// Neither step needs m to be diagonalisable, so Jordan blocks (a double integrator's double
/// pole at z = 1) are handled as they are. Fails when an eigenvalue lies on the closed
/// negative real axis, where no real logarithm exists.
pub fn logm(m: &DMatrix<f64>) -> Result<DMatrix<f64>, LtiError> {
    let n = m.nrows();
    if m.ncols() != n {
        return Err(LtiError(format!(
            "logarithm of a non-square {}x{} matrix",
            n,
            m.ncols()
        )));
    }
    if n == 0 {
        return Ok(m.clone());
    }
    if m.iter().any(|v| !v.is_finite()) {
        return Err(LtiError(
            "logarithm of a matrix with a non-finite entry".into(),
        ));
    }
    for z in m.complex_eigenvalues().iter() {
        if z.re <= 0.0 && z.im.abs() <= 1e-8 * z.norm().max(f64::MIN_POSITIVE) {
            return Err(LtiError(format!(
                "no real logarithm: eigenvalue {} + {}i is on the closed negative real axis",
                z.re, z.im
            )));
        }
    }
    let id = DMatrix::<f64>::identity(n, n);
    let mut x = m.clone();
    let mut squarings = 0;
    while (&x - &id).lp_norm(1) > 0.25 {
        if squarings == 64 {
            return Err(LtiError("logarithm: square roots do not converge".into()));
        }
        x = sqrtm(&x)?;
        squarings += 1;
    }
    let z = (&x - &id) * (&x + &id).try_inverse().ok_or(singular())?;
    let z2 = &z * &z;
    let mut power = z.clone();
    let mut sum = z;
    for k in 1..200 {
        power = &power * &z2;
        let term = &power / (2 * k + 1) as f64;
        sum += &term;
        if term.lp_norm(1) <= f64::EPSILON * 1e-3 * sum.lp_norm(1) {
            return Ok(sum * (2.0 * 2f64.powi(squarings)));
        }
    }
    Err(LtiError("logarithm: the series does not converge".into()))
}

/// The principal square root by the product form of the Denman–Beavers iteration:
/// M₀ = Y₀ = A, M ← (I + (M + M⁻¹)/2)/2, Y ← Y (I + M⁻¹)/2; Y → A^(1/2), M → I.
fn sqrtm(a: &DMatrix<f64>) -> Result<DMatrix<f64>, LtiError> {
    let n = a.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let mut mk = a.clone();
    let mut y = a.clone();
    for _ in 0..100 {
        let inv = mk.clone().try_inverse().ok_or(singular())?;
        y = &y * (&id + &inv) * 0.5;
        mk = (&id * 2.0 + &mk + &inv) * 0.25;
        if (&mk - &id).lp_norm(1) <= 4.0 * n as f64 * f64::EPSILON {
            return Ok(y);
        }
    }
    Err(LtiError(
        "square root: Denman–Beavers does not converge".into(),
    ))
}

fn singular() -> LtiError {
    LtiError("logarithm: a singular matrix on the way (an eigenvalue at 0?)".into())
}

/// `d⁻¹·m·d` for the diagonal `d` (powers of two, so exact) that makes each row and column
/// of `m` about equally large (Parlett and Reinsch, as LAPACK's `dgebal` scales). The
/// eigenvalues are unchanged; computed from the balanced matrix they are as accurate as its
/// smaller norm allows. Returns the balanced matrix and `d`.
pub fn balance(m: &DMatrix<f64>) -> (DMatrix<f64>, Vec<f64>) {
    let n = m.nrows();
    let mut b = m.clone();
    let mut d = vec![1.0; n];
    let mut converged = false;
    while !converged {
        converged = true;
        for i in 0..n {
            let (mut c, mut r) = (0.0, 0.0);
            for j in (0..n).filter(|&j| j != i) {
                c += b[(j, i)].abs();
                r += b[(i, j)].abs();
            }
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let s = c + r;
            let mut f = 1.0;
            let (mut c2, mut r2) = (c, r);
            while c2 < r2 / 2.0 {
                c2 *= 2.0;
                r2 /= 2.0;
                f *= 2.0;
            }
            while c2 >= r2 * 2.0 {
                c2 /= 2.0;
                r2 *= 2.0;
                f /= 2.0;
            }
            if c2 + r2 < 0.95 * s {
                converged = false;
                d[i] *= f;
                for j in 0..n {
                    b[(i, j)] /= f;
                    b[(j, i)] *= f;
                }
            }
        }
    }
    (b, d)
}
