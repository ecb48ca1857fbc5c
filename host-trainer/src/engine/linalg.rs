//! The one small dense solve of the engine: the implicit gradient's
//! (∂_u g)ᵀ w = −ū on the free coordinates, for problems whose ∇²_uu𝓗 is not diagonal
//! (m ≤ 4 for the quadrotor). Gaussian elimination with partial pivoting; no allocation.

/// The matrix was singular to working precision (a pivot below `tiny`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Singular;

/// Solves `M x = rhs` in place for a dense `k × k` row-major `m` (destroyed); on success
/// `rhs` holds x.
///
/// A pivot whose magnitude is at most `1e-13 · max|M|` counts as singular (the
/// Hessian of a strictly concave 𝓗 is far from that; near-singular systems would give a
/// meaningless gradient, and the caller reports them instead).
pub fn solve_in_place(m: &mut [f64], k: usize, rhs: &mut [f64]) -> Result<(), Singular> {
    if m.len() < k * k || rhs.len() < k {
        return Err(Singular);
    }
    if k == 0 {
        return Ok(());
    }
    let scale = m[..k * k].iter().fold(0.0f64, |a, &x| a.max(x.abs()));
    let tiny = 1e-13 * scale;
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Singular);
    }
    for col in 0..k {
        // Partial pivoting: the largest |entry| of this column at or below the diagonal.
        let mut piv = col;
        let mut best = m[col * k + col].abs();
        for row in col + 1..k {
            let v = m[row * k + col].abs();
            if v > best {
                best = v;
                piv = row;
            }
        }
        if best <= tiny || !best.is_finite() {
            return Err(Singular);
        }
        if piv != col {
            for j in 0..k {
                m.swap(col * k + j, piv * k + j);
            }
            rhs.swap(col, piv);
        }
        let d = m[col * k + col];
        for row in col + 1..k {
            let f = m[row * k + col] / d;
            if f != 0.0 {
                for j in col..k {
                    m[row * k + j] -= f * m[col * k + j];
                }
                rhs[row] -= f * rhs[col];
            }
        }
    }
    for col in (0..k).rev() {
        let mut acc = rhs[col];
        for j in col + 1..k {
            acc -= m[col * k + j] * rhs[j];
        }
        rhs[col] = acc / m[col * k + col];
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_system_that_needs_pivoting() {
        // The leading entry is 0: without pivoting elimination would divide by zero.
        let a = [0.0, 2.0, 1.0, 1.0, 1.0, 0.0, 3.0, 0.0, 1.0];
        let x = [1.0, -2.0, 0.5];
        let mut rhs: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| a[i * 3 + j] * x[j]).sum())
            .collect();
        let mut m = a;
        solve_in_place(&mut m, 3, &mut rhs).unwrap();
        for (u, v) in rhs.iter().zip(&x) {
            assert!((u - v).abs() < 1e-14);
        }
        let mut s = [1.0, 2.0, 2.0, 4.0];
        assert_eq!(solve_in_place(&mut s, 2, &mut [1.0, 1.0]), Err(Singular));
        // k = 0 is a valid, empty system.
        assert_eq!(solve_in_place(&mut [], 0, &mut []), Ok(()));
    }
}
