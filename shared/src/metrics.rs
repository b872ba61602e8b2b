//! `metrics.jsonl`: one JSON object a line with `process`, `kind`, `step`, `time` and named scalars.

use serde_json::{Map, Value};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

/// Appends metric records to a run's `metrics.jsonl`, flushing each line so a crash loses nothing
/// already reported and a live viewer sees every record at once.
pub struct MetricsWriter {
    out: BufWriter<File>,
    process: String,
}

impl MetricsWriter {
    /// Opens (appending) `<run_dir>/metrics.jsonl` for records of `process`.
    pub fn open(run_dir: &Path, process: &str) -> std::io::Result<Self> {
        std::fs::create_dir_all(run_dir)?;
        let f = OpenOptions::new().create(true).append(true).open(run_dir.join("metrics.jsonl"))?;
        Ok(Self { out: BufWriter::new(f), process: process.to_string() })
    }

    /// Writes one record; `fields` are the named scalars (non-finite floats become null).
    pub fn write(&mut self, kind: &str, step: u64, fields: Map<String, Value>) -> std::io::Result<()> {
        let time = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0);
        let mut rec = Map::new();
        rec.insert("process".into(), self.process.clone().into());
        rec.insert("kind".into(), kind.into());
        rec.insert("step".into(), step.into());
        rec.insert("time".into(), time.into());
        rec.extend(fields);
        serde_json::to_writer(&mut self.out, &Value::Object(rec))?;
        self.out.write_all(b"\n")?;
        self.out.flush()
    }
}
