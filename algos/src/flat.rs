//! Flattened actor parameters, conjugate gradient, the exact Fisher-vector product and the
//! backtracking line search shared by TRPO, TRPO-Lag and CPO.

use candle_core::{Tensor, Var, D};

use crate::nets::{ActorCritic, Head, Mlp, DEVICE};
use crate::on_policy::UpdateData;
use crate::Result;

/// The actor's parameters in name order (the map is sorted), the order of every flat vector.
pub fn actor_params(ac: &ActorCritic) -> Vec<(String, Var)> {
    ac.params
        .iter()
        .filter(|(k, _)| k.starts_with("actor."))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect()
}

pub fn get_flat(params: &[(String, Var)]) -> Result<Vec<f32>> {
    let mut out = vec![];
    for (_, v) in params {
        out.extend(v.as_tensor().flatten_all()?.to_vec1::<f32>()?);
    }
    Ok(out)
}

pub fn set_flat(params: &[(String, Var)], flat: &[f32]) -> Result<()> {
    let mut at = 0;
    for (_, v) in params {
        let n = v.elem_count();
        v.set(&Tensor::from_slice(&flat[at..at + n], v.dims(), &DEVICE)?)?;
        at += n;
    }
    anyhow::ensure!(
        at == flat.len(),
        "flat vector has {} values, params {at}",
        flat.len()
    );
    Ok(())
}

/// The gradient of `loss` with respect to `params`, flattened (zeros where it does not
/// depend on a parameter).
pub fn flat_grad(loss: &Tensor, params: &[(String, Var)]) -> Result<Vec<f32>> {
    let grads = loss.backward()?;
    let mut out = vec![];
    for (_, v) in params {
        match grads.get(v.as_tensor()) {
            Some(g) => out.extend(g.flatten_all()?.to_vec1::<f32>()?),
            None => out.extend(std::iter::repeat_n(0.0, v.elem_count())),
        }
    }
    Ok(out)
}

pub fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum()
}

/// Solves A x = b for symmetric positive definite A given as a product, by conjugate
/// gradient (`iters` steps, stopping once rᵀr < `tol`), from x = 0.
pub fn conjugate_gradient(
    mut avp: impl FnMut(&[f32]) -> Result<Vec<f32>>,
    b: &[f32],
    iters: usize,
    tol: f64,
) -> Result<Vec<f32>> {
    let mut x = vec![0.0f32; b.len()];
    let mut r = b.to_vec();
    let mut p = b.to_vec();
    let mut rr = dot(&r, &r);
    for _ in 0..iters {
        if rr < tol {
            break;
        }
        let ap = avp(&p)?;
        let alpha = rr / (dot(&p, &ap) + 1e-12);
        for i in 0..x.len() {
            x[i] += (alpha * p[i] as f64) as f32;
            r[i] -= (alpha * ap[i] as f64) as f32;
        }
        let rr_new = dot(&r, &r);
        let beta = rr_new / rr;
        for i in 0..p.len() {
            p[i] = (r[i] as f64 + beta * p[i] as f64) as f32;
        }
        rr = rr_new;
    }
    Ok(x)
}

/// Forward-mode derivative of an MLP: its output and the output's directional derivative
/// along the parameter tangents `dw` (one (dW, db) per layer).
fn mlp_jvp(net: &Mlp, x: &Tensor, dw: &[(Tensor, Tensor)]) -> Result<(Tensor, Tensor)> {
    let layers = net.layers();
    let mut h = x.clone();
    let mut dh = x.zeros_like()?;
    for (i, ((w, b), (tw, tb))) in layers.iter().zip(dw).enumerate() {
        let z = h.matmul(w.as_tensor())?.broadcast_add(b.as_tensor())?;
        let dz = dh
            .matmul(w.as_tensor())?
            .add(&h.matmul(tw)?)?
            .broadcast_add(tb)?;
        if i + 1 < layers.len() {
            h = z.tanh()?;
            // d tanh = (1 − tanh²)·dz
            dh = h.sqr()?.affine(-1.0, 1.0)?.mul(&dz)?;
        } else {
            h = z;
            dh = dz;
        }
    }
    Ok((h, dh))
}

/// The exact Fisher information of the policy at `obs` times `v` (a flat vector in
/// [`actor_params`] order), plus `damping·v`:
/// F v = (1/B) Σ_s J_sᵀ M_s J_s v, with J_s the Jacobian of the distribution's parameters and
/// M_s their Fisher matrix — diag(1/σ²) for Gaussian means and 2 for each log-std, diag(p) − ppᵀ
/// for logits. J v is computed in forward mode, Jᵀ(·) by one backward pass.
pub fn fisher_vector_product(
    ac: &ActorCritic,
    params: &[(String, Var)],
    obs: &Tensor,
    v: &[f32],
    damping: f64,
) -> Result<Vec<f32>> {
    // Split v into per-parameter tensors, by name.
    let mut at = 0;
    let mut tangent = std::collections::BTreeMap::new();
    for (name, var) in params {
        let n = var.elem_count();
        tangent.insert(
            name.clone(),
            Tensor::from_slice(&v[at..at + n], var.dims(), &DEVICE)?,
        );
        at += n;
    }
    let nl = ac.actor.net.layers().len();
    let dw: Vec<(Tensor, Tensor)> = (0..nl)
        .map(|i| {
            (
                tangent[&format!("actor.{i}.weight")].clone(),
                tangent[&format!("actor.{i}.bias")].clone(),
            )
        })
        .collect();
    let (out, jv) = mlp_jvp(&ac.actor.net, obs, &dw)?;
    let b = obs.dim(0)? as f64;
    let jv = jv.detach();
    let (u, log_std_part) = match &ac.actor.head {
        Head::Gaussian { log_std } => {
            let inv_var = log_std.as_tensor().affine(-2.0, 0.0)?.exp()?.detach();
            (
                jv.broadcast_mul(&inv_var)?,
                Some(tangent["actor.log_std"].affine(2.0, 0.0)?),
            )
        }
        Head::Categorical { .. } => {
            let p = candle_nn::ops::softmax(&out, D::Minus1)?.detach();
            // (diag(p) − ppᵀ) jv = p ⊙ jv − p (pᵀ jv)
            let pj = p.mul(&jv)?;
            let s = pj.sum_keepdim(D::Minus1)?;
            (pj.sub(&p.broadcast_mul(&s)?)?, None)
        }
    };
    // Jᵀ u / B: the gradient of Σ out ⊙ u / B (u held constant).
    let surrogate = out.mul(&u.detach())?.sum_all()?.affine(1.0 / b, 0.0)?;
    let grads = surrogate.backward()?;
    let mut fv = vec![];
    for (name, var) in params {
        if name == "actor.log_std" {
            let part = log_std_part.as_ref().expect("Gaussian head");
            fv.extend(part.flatten_all()?.to_vec1::<f32>()?);
        } else {
            match grads.get(var.as_tensor()) {
                Some(g) => fv.extend(g.flatten_all()?.to_vec1::<f32>()?),
                None => fv.extend(std::iter::repeat_n(0.0, var.elem_count())),
            }
        }
    }
    for (f, x) in fv.iter_mut().zip(v) {
        *f += (damping * *x as f64) as f32;
    }
    Ok(fv)
}

/// Mean KL(old ‖ π_θ) over `d` at the current parameters.
pub fn mean_kl(ac: &ActorCritic, d: &UpdateData) -> Result<Tensor> {
    Ok(ac
        .actor
        .dist(&d.obs)?
        .kl_from(&d.dist_old, d.log_std_old.as_ref())?
        .mean_all()?)
}

/// mean(ratio · adv) at the current parameters (the surrogate to maximise).
pub fn surrogate(ac: &ActorCritic, d: &UpdateData, adv: &Tensor) -> Result<Tensor> {
    let logp = ac.actor.dist(&d.obs)?.log_prob(&d.actions)?;
    Ok(logp.sub(&d.logp_old)?.exp()?.mul(adv)?.mean_all()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::{matrix, ActionKind};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn cg_solves_random_spd_systems() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for n in [3, 8, 20] {
            let m: Vec<f64> = (0..n * n).map(|_| crate::nets::randn(&mut rng)).collect();
            // A = MᵀM + I
            let a: Vec<f64> = (0..n * n)
                .map(|ij| {
                    let (i, j) = (ij / n, ij % n);
                    (0..n).map(|k| m[k * n + i] * m[k * n + j]).sum::<f64>()
                        + if i == j { 1.0 } else { 0.0 }
                })
                .collect();
            let b: Vec<f32> = (0..n)
                .map(|_| crate::nets::randn(&mut rng) as f32)
                .collect();
            let avp = |p: &[f32]| -> Result<Vec<f32>> {
                Ok((0..n)
                    .map(|i| (0..n).map(|j| a[i * n + j] * p[j] as f64).sum::<f64>() as f32)
                    .collect())
            };
            let x = conjugate_gradient(avp, &b, 4 * n, 1e-12).unwrap();
            let ax = avp(&x).unwrap();
            let err: f64 = ax
                .iter()
                .zip(&b)
                .map(|(p, q)| (p - q).abs() as f64)
                .fold(0.0, f64::max);
            assert!(err < 1e-3, "n = {n}: residual {err}");
        }
    }

    /// F v against a central finite difference of ∇KL(old ‖ θ) at θ = old.
    fn check_fvp(kind: ActionKind) {
        let ac = ActorCritic::new(3, kind, 0, &[5], -0.3, 4).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let obs_data: Vec<f32> = (0..6 * 3)
            .map(|_| crate::nets::randn(&mut rng) as f32)
            .collect();
        let obs = matrix(&obs_data, 3).unwrap();
        let params = actor_params(&ac);
        let theta = get_flat(&params).unwrap();
        let v: Vec<f32> = (0..theta.len())
            .map(|_| crate::nets::randn(&mut rng) as f32)
            .collect();
        let old = ac.actor.dist(&obs).unwrap();
        let (old_out, old_ls) = (
            old.out.detach(),
            old.log_std.map(|t| t.copy().unwrap().detach()),
        );
        let grad_kl_at = |eps: f32| -> Vec<f32> {
            let shifted: Vec<f32> = theta.iter().zip(&v).map(|(t, x)| t + eps * x).collect();
            set_flat(&params, &shifted).unwrap();
            let kl = ac
                .actor
                .dist(&obs)
                .unwrap()
                .kl_from(&old_out, old_ls.as_ref())
                .unwrap()
                .mean_all()
                .unwrap();
            flat_grad(&kl, &params).unwrap()
        };
        let eps = 1e-2;
        let (gp, gm) = (grad_kl_at(eps), grad_kl_at(-eps));
        set_flat(&params, &theta).unwrap();
        let fd: Vec<f32> = gp
            .iter()
            .zip(&gm)
            .map(|(a, b)| (a - b) / (2.0 * eps))
            .collect();
        let fv = fisher_vector_product(&ac, &params, &obs, &v, 0.0).unwrap();
        let scale = fd.iter().map(|x| x.abs()).fold(0.0f32, f32::max);
        for (i, (a, b)) in fv.iter().zip(&fd).enumerate() {
            assert!((a - b).abs() < 2e-2 * scale, "{kind:?} [{i}]: {a} vs {b}");
        }
        let damped = fisher_vector_product(&ac, &params, &obs, &v, 0.1).unwrap();
        assert!((damped[0] - fv[0] - 0.1 * v[0]).abs() < 1e-5);
    }

    #[test]
    fn fisher_vector_product_matches_finite_difference_hessian_of_kl() {
        check_fvp(ActionKind::Continuous { dim: 2 });
        check_fvp(ActionKind::Discrete { n: 3 });
    }
}
