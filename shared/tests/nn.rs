//! The neural-network core against finite differences (on an independent f64 reference), the
//! closed-form KL against Monte Carlo, and checkpoint round trips and damage.

use arcrl_shared::nn::checkpoint::{load_policy, save_policy};
use arcrl_shared::nn::gaussian::{kl, log_prob};
use arcrl_shared::nn::{Activation, Mlp, MlpWork, Policy};
use arcrl_shared::rng::Rng;

fn reference_forward(mlp: &Mlp, p: &[f64], x: &[f64]) -> Vec<f64> {
    mlp.reference_forward_f64(p, x)
}

fn setup(act: Activation) -> (Mlp, Vec<f32>, Vec<f32>, usize) {
    let mlp = Mlp::new(&[3, 7, 5, 2], act);
    let mut rng = Rng::new(4);
    let params = mlp.init(&mut rng, 1.0);
    let rows = 4;
    let x: Vec<f32> = (0..rows * 3).map(|_| rng.range(-1.0, 1.0)).collect();
    (mlp, params, x, rows)
}

fn objective(mlp: &Mlp, p: &[f64], x: &[f64], rows: usize, w: &[f64]) -> f64 {
    let (din, dout) = (mlp.input_dim(), mlp.output_dim());
    (0..rows)
        .map(|r| {
            let y = reference_forward(mlp, p, &x[r * din..(r + 1) * din]);
            (0..dout).map(|c| y[c] * w[r * dout + c]).sum::<f64>()
        })
        .sum()
}

#[test]
fn gradient_jvp_and_input_gradient_match_finite_differences() {
    for act in [Activation::Tanh, Activation::Relu] {
        let (mlp, params, x, rows) = setup(act);
        let mut work = MlpWork::default();
        let mut out = vec![0.0; rows * 2];
        mlp.forward(&params, &x, rows, &mut work, &mut out);
        let p64: Vec<f64> = params.iter().map(|&v| v as f64).collect();
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        // Forward agrees with the reference.
        for r in 0..rows {
            let y = reference_forward(&mlp, &p64, &x64[r * 3..r * 3 + 3]);
            for c in 0..2 {
                assert!((out[r * 2 + c] as f64 - y[c]).abs() < 1e-5);
            }
        }
        // VJP: weights w on the outputs, gradient of Σ w·y.
        let w: Vec<f32> = (0..rows * 2).map(|i| ((i as f32) * 0.7).cos()).collect();
        let w64: Vec<f64> = w.iter().map(|&v| v as f64).collect();
        let mut grad = vec![0.0; mlp.num_params()];
        let mut gin = vec![0.0; rows * 3];
        mlp.backward(&params, &mut work, &w, &mut grad, Some(&mut gin));
        let h = 1e-6;
        for k in 0..mlp.num_params() {
            let (mut pp, mut pm) = (p64.clone(), p64.clone());
            pp[k] += h;
            pm[k] -= h;
            let fd =
                (objective(&mlp, &pp, &x64, rows, &w64) - objective(&mlp, &pm, &x64, rows, &w64)) / (2.0 * h);
            assert!(
                (grad[k] as f64 - fd).abs() < 1e-4 * (1.0 + fd.abs()),
                "{act:?} param {k}: {} vs {fd}",
                grad[k]
            );
        }
        for k in 0..rows * 3 {
            let (mut xp, mut xm) = (x64.clone(), x64.clone());
            xp[k] += h;
            xm[k] -= h;
            let fd =
                (objective(&mlp, &p64, &xp, rows, &w64) - objective(&mlp, &p64, &xm, rows, &w64)) / (2.0 * h);
            assert!(
                (gin[k] as f64 - fd).abs() < 1e-4 * (1.0 + fd.abs()),
                "{act:?} input {k}: {} vs {fd}",
                gin[k]
            );
        }
        // JVP: directional derivative of every output along v.
        let mut rng = Rng::new(8);
        let v: Vec<f32> = (0..mlp.num_params()).map(|_| rng.range(-1.0, 1.0)).collect();
        let mut t = vec![0.0; rows * 2];
        mlp.jvp(&params, &mut work, &v, &mut t);
        for r in 0..rows {
            let pp: Vec<f64> = p64.iter().zip(&v).map(|(p, v)| p + h * *v as f64).collect();
            let pm: Vec<f64> = p64.iter().zip(&v).map(|(p, v)| p - h * *v as f64).collect();
            let yp = reference_forward(&mlp, &pp, &x64[r * 3..r * 3 + 3]);
            let ym = reference_forward(&mlp, &pm, &x64[r * 3..r * 3 + 3]);
            for c in 0..2 {
                let fd = (yp[c] - ym[c]) / (2.0 * h);
                assert!(
                    (t[r * 2 + c] as f64 - fd).abs() < 1e-4 * (1.0 + fd.abs()),
                    "{act:?} jvp {} vs {fd}",
                    t[r * 2 + c]
                );
            }
        }
    }
}

#[test]
fn parallel_chunks_agree_with_one_chunk() {
    // More rows than one chunk: the rayon split must give the same answers as row-by-row.
    let mlp = Mlp::new(&[4, 16, 3], Activation::Tanh);
    let mut rng = Rng::new(2);
    let params = mlp.init(&mut rng, 1.0);
    let rows = arcrl_shared::nn::mlp::CHUNK * 2 + 17;
    let x: Vec<f32> = (0..rows * 4).map(|_| rng.range(-1.0, 1.0)).collect();
    let mut work = MlpWork::default();
    let mut out = vec![0.0; rows * 3];
    mlp.forward(&params, &x, rows, &mut work, &mut out);
    let ones = vec![1.0; rows * 3];
    let mut grad = vec![0.0; mlp.num_params()];
    mlp.backward(&params, &mut work, &ones, &mut grad, None);
    let mut single = MlpWork::default();
    let mut sum = vec![0.0f64; mlp.num_params()];
    for r in (0..rows).step_by(997) {
        let mut o = vec![0.0; 3];
        mlp.forward(&params, &x[r * 4..r * 4 + 4], 1, &mut single, &mut o);
        assert_eq!(&o[..], &out[r * 3..r * 3 + 3]);
    }
    for r in 0..rows {
        let mut o = vec![0.0; 3];
        mlp.forward(&params, &x[r * 4..r * 4 + 4], 1, &mut single, &mut o);
        let mut g = vec![0.0; mlp.num_params()];
        mlp.backward(&params, &mut single, &[1.0; 3], &mut g, None);
        sum.iter_mut().zip(&g).for_each(|(s, g)| *s += *g as f64);
    }
    for (a, b) in grad.iter().zip(&sum) {
        assert!((*a as f64 - b).abs() < 1e-3 * (1.0 + b.abs()), "{a} vs {b}");
    }
}

#[test]
fn closed_form_kl_matches_monte_carlo() {
    let (m1, s1, m2, s2) = ([0.3f32, -1.0], [0.1f32, -0.4], [-0.2f32, -0.5], [0.3f32, 0.2]);
    let mut rng = Rng::new(5);
    let n = 400_000;
    let mut mc = 0.0f64;
    for _ in 0..n {
        let a = [m1[0] + s1[0].exp() * rng.normal(), m1[1] + s1[1].exp() * rng.normal()];
        mc += (log_prob(&a, &m1, &s1) - log_prob(&a, &m2, &s2)) as f64;
    }
    mc /= n as f64;
    let exact = kl(&m1, &s1, &m2, &s2) as f64;
    assert!((mc - exact).abs() < 0.01, "MC {mc} vs closed form {exact}");
    assert_eq!(kl(&m1, &s1, &m1, &s1), 0.0);
}

#[test]
fn policy_checkpoint_round_trips_and_damage_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("policy.safetensors");
    let policy = Policy::gaussian(4, 2, &[150, 100, 50]);
    let params = policy.init(&mut Rng::new(1));
    save_policy(&path, &policy, &params, 17).unwrap();
    let (p2, params2, version) = load_policy(&path).unwrap();
    assert_eq!((p2, params2, version), (policy.clone(), params.clone(), 17));
    // Truncated file.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = load_policy(&path).unwrap_err().to_string();
    assert!(err.contains("truncated") && err.contains("policy.safetensors"), "{err}");
    // Shape metadata that does not match the parameters.
    let wrong = Policy::gaussian(4, 2, &[150, 100, 50]);
    save_policy(&path, &wrong, &params[..params.len() - 1], 1).unwrap();
    let err = load_policy(&path).unwrap_err().to_string();
    assert!(err.contains("need"), "{err}");
    assert!(load_policy(&dir.path().join("missing.safetensors")).is_err());
}

#[test]
fn a_checkpoint_the_disk_refuses_is_an_error_naming_it_and_the_previous_one_still_loads() {
    use arcrl_shared::nn::checkpoint::{refused_write_in, CheckpointError};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("policy.safetensors");
    let policy = Policy::gaussian(4, 2, &[8]);
    let mut rng = Rng::new(3);
    let old = policy.init(&mut rng);
    save_policy(&path, &policy, &old, 1).unwrap();
    // A full disk: the temporary file the write goes through is /dev/full, where every write
    // fails with ENOSPC (a read-only directory cannot be made for root, which ignores modes).
    std::os::unix::fs::symlink("/dev/full", path.with_extension("safetensors.tmp")).unwrap();
    let new = policy.init(&mut rng);
    let err = save_policy(&path, &policy, &new, 2).unwrap_err();
    let text = err.to_string();
    assert!(text.contains("policy.safetensors") && text.contains("cannot write"), "{text}");
    assert!(
        matches!(&err, CheckpointError::Write { source, .. } if source.raw_os_error() == Some(28)),
        "{err:?}"
    );
    assert!(err.is_refused_write() && refused_write_in(&err));
    let (_, params, version) = load_policy(&path).unwrap();
    assert_eq!((params, version), (old, 1), "the previous checkpoint is intact");
    // A damaged file on reading is not a refused write: a restart may well get past it.
    std::fs::write(&path, b"junk").unwrap();
    assert!(!refused_write_in(&load_policy(&path).unwrap_err()));
}

#[test]
fn orthogonal_init_gives_orthonormal_columns_or_rows_times_the_gain() {
    let mlp = Mlp::new(&[3, 8, 2], Activation::Tanh);
    let p = mlp.init_orthogonal(&mut Rng::new(5), 0.5);
    assert_eq!(p.len(), mlp.num_params());
    // Layer 0 is 3 × 8 (rows orthonormal, gain √2), then 8 biases; layer 1 is 8 × 2 (columns
    // orthonormal, gain 0.5), then 2 biases.
    let (w0, rest) = p.split_at(24);
    let (b0, rest) = rest.split_at(8);
    let (w1, b1) = rest.split_at(16);
    let dot = |x: &dyn Fn(usize) -> f32, y: &dyn Fn(usize) -> f32, n: usize| {
        (0..n).map(|k| x(k) * y(k)).sum::<f32>()
    };
    for a in 0..3 {
        for c in 0..3 {
            let d = dot(&|k| w0[a * 8 + k], &|k| w0[c * 8 + k], 8);
            assert!((d - if a == c { 2.0 } else { 0.0 }).abs() < 1e-4, "rows {a},{c}: {d}");
        }
    }
    for a in 0..2 {
        for c in 0..2 {
            let d = dot(&|k| w1[k * 2 + a], &|k| w1[k * 2 + c], 8);
            assert!((d - if a == c { 0.25 } else { 0.0 }).abs() < 1e-5, "columns {a},{c}: {d}");
        }
    }
    assert!(b0.iter().chain(b1).all(|&b| b == 0.0));
}

#[test]
fn checkpoints_of_the_same_tensors_are_the_same_bytes_and_load_back() {
    use arcrl_shared::nn::checkpoint::{load, save};
    use std::collections::HashMap;
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (vec![1.0f32, -2.5, 3.25], vec![0.5f32; 7]);
    let meta = || -> HashMap<String, String> {
        (0..12).map(|i| (format!("key{i}"), format!("value \"{i}\""))).collect()
    };
    let mut files = Vec::new();
    for k in 0..3 {
        let path = dir.path().join(format!("c{k}.safetensors"));
        save(&path, &[("a", &a), ("b", &b)], meta()).unwrap();
        files.push(std::fs::read(&path).unwrap());
    }
    // Each `meta()` is a HashMap with its own random iteration order.
    assert!(files.iter().all(|f| *f == files[0]), "the bytes depend on the metadata map's order");
    let back = load(&dir.path().join("c0.safetensors")).unwrap();
    assert_eq!(back.tensors["a"], a);
    assert_eq!(back.tensors["b"], b);
    assert_eq!(back.metadata, meta());
}
