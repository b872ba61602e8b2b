//! `arcrl bench phi`: round trip of the `arcrl/phi` service against evaluating φ in this process,
//! beside this machine's GEMM peak.

use super::percentiles_us;
use anyhow::Result;
use arcrl_shared::rng::Rng;
use std::time::Instant;

/// Side of the square products [`gemm_rate`] times: large enough for the kernel's full
/// speed, small enough to stay in cache.
const PEAK_GEMM_SIDE: usize = 256;

/// This machine's f32 GEMM rate (GFLOP/s) on one thread for `seconds`: 256³ products through
/// `matrixmultiply`, or through [`arcrl_shared::nn::dense`] if `dense` (W packed every product,
/// as φ's layers do).
fn gemm_rate(seconds: f64, dense: bool) -> f64 {
    use arcrl_shared::nn::{dense as kernel, gemm::gemm};
    let n = PEAK_GEMM_SIDE;
    let a: Vec<f32> = (0..n * n).map(|i| (i % 7) as f32 * 0.1).collect();
    let bias = vec![0.0f32; n];
    let (mut c, mut packed) = (vec![0.0f32; n * n], Vec::new());
    let mut product = |c: &mut [f32]| {
        if dense {
            kernel::layer(n, n, n, &a, &a, &bias, c, &mut packed);
        } else {
            gemm(n, n, n, &a, false, &a, false, c, 0.0);
        }
    };
    product(&mut c); // warm-up
    let (t0, mut products) = (Instant::now(), 0u64);
    while t0.elapsed().as_secs_f64() < seconds {
        product(&mut c);
        std::hint::black_box(&c);
        products += 1;
    }
    products as f64 * 2.0 * (n * n * n) as f64 / t0.elapsed().as_secs_f64() / 1e9
}

/// [`gemm_rate`] on every rayon thread at once, one product each: the all-core ceiling.
fn gemm_rate_all(seconds: f64, dense: bool) -> f64 {
    rayon::broadcast(|_| gemm_rate(seconds, dense)).into_iter().sum()
}

/// Rounds of [`run`]: each times the GEMM peak right beside each φ measurement, so that the
/// fractions compare numbers taken under the same load of this shared host.
const PHI_ROUNDS: usize = 5;

/// Seconds of each call of `call`, called for at least `seconds` and at least 3 times.
fn time_calls(seconds: f64, mut call: impl FnMut() -> Result<()>) -> Result<Vec<f64>> {
    let mut took = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < seconds || took.len() < 3 {
        let t = Instant::now();
        call()?;
        took.push(t.elapsed().as_secs_f64());
    }
    Ok(took)
}

/// The median of `v`.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub(super) fn run(json: bool, batches: &[usize], sd: usize, seconds: f64) -> Result<()> {
    use arcrl_repserver::service::{PhiModel, PhiService};
    use arcrl_shared::ipc::{Limits, Transport};
    use arcrl_shared::nn::InferScratch;
    use arcrl_shared::phi::PhiClient;
    use arcrl_shared::repr::{phi_network, ReprConfig};
    use rayon::prelude::*;
    use std::time::Duration;
    let cfg = ReprConfig { max_request_states: *batches.iter().max().unwrap_or(&1), ..ReprConfig::default() };
    let net = phi_network(sd, &cfg);
    let params = net.init(&mut Rng::new(5), 1.0);
    let prefix = format!("arcrlbench{}_", std::process::id());
    let limits = Limits { actors: 1 };
    let model = PhiModel { version: 1, net: net.clone(), params: params.clone() };
    let service = PhiService::start(
        &prefix,
        limits,
        arcrl_shared::ipc::Mapping::Phi,
        sd,
        cfg.max_request_states,
        model,
    )?;
    let t = Transport::new(&prefix, "bench-client", limits)?;
    let mut client = PhiClient::new(&t, sd, &cfg)?;
    let timeout = Duration::from_secs(10);
    // The server starts asynchronously: wait for its first answer.
    let start = Instant::now();
    while client.query(&vec![0.0; sd], Duration::from_millis(200)).is_err() {
        anyhow::ensure!(start.elapsed() < Duration::from_secs(10), "the φ server did not come up");
    }
    // The ceiling: the faster kernel φ's layers may run on, so that a faster kernel raises the bar
    // with it.
    let dense = arcrl_shared::nn::dense::available();
    let mm_rate = gemm_rate(0.5, false);
    let dense_rate = if dense { gemm_rate(0.5, true) } else { 0.0 };
    let (peak_dense, peak_kernel) =
        if dense_rate > mm_rate { (true, "dense AVX2") } else { (false, "matrixmultiply") };
    // φ's forward pass: 2 · d_in · d_out per layer and state (biases and ReLUs are noise beside it).
    let flops_per_state: f64 = net.sizes.windows(2).map(|w| 2.0 * (w[0] * w[1]) as f64).sum();
    let threads = rayon::current_num_threads();
    if !json {
        println!(
            "f32 GEMM on one core ({PEAK_GEMM_SIDE}³ products): matrixmultiply {mm_rate:.1} GFLOP/s{}; the \
             peak is {peak_kernel}'s, timed beside each measurement ({PHI_ROUNDS} rounds, medians); φ costs \
             {:.1} kFLOP a state",
            if dense { format!(", dense AVX2 {dense_rate:.1}") } else { String::new() },
            flops_per_state / 1e3
        );
        println!(
            "{:>7} {:>10} {:>10} {:>14} {:>14} {:>8}  fraction of the GEMM peak: served (all cores), in-process on one core, in-process on all {threads}",
            "batch", "p50 µs", "p99 µs", "states/s", "local states/s", "ratio"
        );
    }
    let mut rng = Rng::new(6);
    let gflops = |states: usize, secs: &[f64]| {
        states as f64 * secs.len() as f64 / secs.iter().sum::<f64>() * flops_per_state / 1e9
    };
    for &b in batches {
        let states: Vec<f32> = (0..b * sd).map(|_| rng.range(-1.0, 1.0)).collect();
        let (mut rtt, mut local, mut parallel) = (Vec::new(), Vec::new(), Vec::new());
        let (mut served_frac, mut local_frac, mut parallel_frac) = (Vec::new(), Vec::new(), Vec::new());
        let mut peaks_all = Vec::new();
        let mut out = vec![0.0; b * net.output_dim()];
        let mut scratch = InferScratch::default();
        // The server's own split over every core, in this process: what the transport adds to it.
        let rows = b.div_ceil(threads);
        let mut scratches = vec![InferScratch::default(); threads];
        for _ in 0..20 {
            client.query(&states, timeout)?; // warm-up: segments sized, caches hot
        }
        let slice = seconds / PHI_ROUNDS as f64;
        for _ in 0..PHI_ROUNDS {
            let peak_all = gemm_rate_all(0.15, peak_dense);
            let round = time_calls(slice, || {
                std::hint::black_box(client.query(&states, timeout))?;
                Ok(())
            })?;
            served_frac.push(gflops(b, &round) / peak_all);
            rtt.extend(round);
            let round = time_calls(slice / 2.0, || {
                states
                    .par_chunks(rows * sd)
                    .zip(out.par_chunks_mut(rows * net.output_dim()))
                    .zip(scratches.par_iter_mut())
                    .for_each(|((x, o), s)| net.infer(&params, x, o, s));
                std::hint::black_box(&out);
                Ok(())
            })?;
            parallel_frac.push(gflops(b, &round) / peak_all);
            parallel.extend(round);
            peaks_all.push(peak_all);
            let peak_one = gemm_rate(0.1, peak_dense);
            let round = time_calls(slice / 2.0, || {
                net.infer(&params, &states, &mut out, &mut scratch);
                std::hint::black_box(&out);
                Ok(())
            })?;
            local_frac.push(gflops(b, &round) / peak_one);
            local.extend(round);
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (sps, lsps, psps) = (b as f64 / mean(&rtt), b as f64 / mean(&local), b as f64 / mean(&parallel));
        let (p50, p99) = percentiles_us(&mut rtt);
        let (lp50, _) = percentiles_us(&mut local);
        let (frac, lfrac, pfrac) = (median(served_frac), median(local_frac), median(parallel_frac));
        if json {
            println!(
                "{}",
                serde_json::json!({"bench": "phi", "batch": b, "state_dim": sd, "latent_dim": net.output_dim(),
                    "hidden": cfg.hidden, "requests": rtt.len(), "p50_us": p50, "p99_us": p99,
                    "states_per_sec": sps, "local_p50_us": lp50, "local_states_per_sec": lsps,
                    "local_all_cores_states_per_sec": psps,
                    "ratio_to_local": sps / lsps, "server": "own thread pool and node of this process",
                    "flops_per_state": flops_per_state, "gflops": sps * flops_per_state / 1e9,
                    "gemm_one_core_gflops_matrixmultiply": mm_rate, "gemm_one_core_gflops_dense": dense_rate,
                    "gemm_peak_kernel": peak_kernel, "gemm_peak_all_cores_gflops_median": median(peaks_all),
                    "fraction_of_all_cores_peak": frac, "local_fraction_of_one_core_peak": lfrac,
                    "local_all_cores_fraction_of_all_cores_peak": pfrac, "rounds": PHI_ROUNDS})
            );
        } else {
            println!(
                "{b:>7} {p50:>10.1} {p99:>10.1} {sps:>14.0} {lsps:>14.0} {:>8.2}  {frac:.2} / {lfrac:.2} / {pfrac:.2}",
                sps / lsps
            );
        }
    }
    drop(client);
    service.stop();
    drop(t);
    for f in crate::launch::shm::leftover_files(&prefix) {
        let _ = std::fs::remove_file(f);
    }
    Ok(())
}
