//! `arcrl embed <run-dir>`: states as CSV on stdin (one state a line, comma- or
//! whitespace-separated; `#` comments and blank lines skipped) → their embeddings as CSV on
//! stdout, from the run's newest φ checkpoint. Lines are read and written in blocks, so any
//! number of states streams through in constant memory.

use anyhow::{bail, Context, Result};
use arcrl_shared::nn::InferScratch;
use arcrl_shared::phi::load_phi;
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use std::io::{BufRead, BufWriter, Write};
use std::path::PathBuf;

/// Arguments of `arcrl embed`.
#[derive(Args, Debug, Clone)]
pub struct EmbedArgs {
    /// Run directory holding `checkpoints/phi.safetensors` (or the path of a φ checkpoint).
    pub run_dir: PathBuf,
}

/// States embedded per block.
const BLOCK: usize = 4096;

/// Runs `arcrl embed`.
pub fn run(args: EmbedArgs) -> Result<()> {
    let path = if args.run_dir.is_dir() { RunDir::new(&args.run_dir).phi() } else { args.run_dir.clone() };
    let (net, params, version) = load_phi(&path).with_context(|| {
        format!("no usable φ in {} (has the representation server run?)", args.run_dir.display())
    })?;
    let (sd, k) = (net.input_dim(), net.output_dim());
    eprintln!("arcrl embed: φ v{version} from {}, state {sd} → latent {k}", path.display());
    let stdin = std::io::stdin().lock();
    let mut out = BufWriter::new(std::io::stdout().lock());
    let (mut states, mut z, mut scratch) =
        (Vec::with_capacity(BLOCK * sd), Vec::new(), InferScratch::default());
    let mut flush = |states: &mut Vec<f32>, out: &mut BufWriter<_>| -> Result<()> {
        z.resize(states.len() / sd * k, 0.0);
        net.infer(&params, states, &mut z, &mut scratch);
        for row in z.chunks_exact(k) {
            let line: Vec<String> = row.iter().map(|v| v.to_string()).collect();
            writeln!(out, "{}", line.join(","))?;
        }
        states.clear();
        Ok(())
    };
    for (i, line) in stdin.lines().enumerate() {
        let line = line.context("reading stdin")?;
        let text = line.split('#').next().unwrap_or("").trim();
        if text.is_empty() {
            continue;
        }
        let before = states.len();
        for field in text.split(|c: char| c == ',' || c.is_whitespace()).filter(|f| !f.is_empty()) {
            let v: f32 =
                field.parse().with_context(|| format!("line {}: `{field}` is not a number", i + 1))?;
            if !v.is_finite() {
                bail!("line {}: `{field}` is not finite", i + 1);
            }
            states.push(v);
        }
        if states.len() - before != sd {
            bail!("line {}: {} values, φ takes states of dimension {sd}", i + 1, states.len() - before);
        }
        if states.len() == BLOCK * sd {
            flush(&mut states, &mut out)?;
        }
    }
    flush(&mut states, &mut out)?;
    out.flush()?;
    Ok(())
}
