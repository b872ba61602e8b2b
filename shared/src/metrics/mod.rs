//! `metrics.jsonl`: one JSON object a line with `process`, `kind`, `step`, `time` and named scalars;
//! the same scalars go to TensorBoard event files under `tensorboard/<process>/`. [`Record`] is
//! that line, typed, for every reader.

mod record;

pub use record::{read_records, Record, Tail};

use crate::ipc::{send_metrics, MetricsHeader, MetricsPublisher, Transport, TransportError};
use crate::run_dir::RunDir;
use crate::tensorboard::EventWriter;
use serde_json::{Map, Value};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Appends metric records to a run's `metrics.jsonl`, flushing each line so a crash loses nothing
/// already reported and a live viewer sees every record at once. Every numeric field of a record
/// also becomes a TensorBoard scalar `<kind>/<field>` at the record's step, in this process's own
/// event file (a restarted process starts a new file; TensorBoard reads them as one run).
pub struct MetricsWriter {
    out: BufWriter<File>,
    events: EventWriter,
    process: String,
    live: Option<Live>,
}

/// The live side: records and heartbeats on `arcrl/metrics`.
struct Live {
    publisher: MetricsPublisher,
    last_sent: Instant,
}

/// The named fields of a record written as a JSON object (`json!({...})`); anything else gives none.
pub fn fields(value: Value) -> Map<String, Value> {
    match value {
        Value::Object(map) => map,
        _ => Map::new(),
    }
}

/// A process that sent nothing for this long sends a heartbeat at its next [`MetricsWriter::beat`].
pub const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);

fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

impl MetricsWriter {
    /// Opens (appending) `<run_dir>/metrics.jsonl` for records of `process`, and a new event file
    /// in `<run_dir>/tensorboard/<process>/`.
    pub fn open(run_dir: &Path, process: &str) -> std::io::Result<Self> {
        std::fs::create_dir_all(run_dir)?;
        let dir = RunDir::new(run_dir);
        let f = OpenOptions::new().create(true).append(true).open(dir.metrics())?;
        let events = EventWriter::create(&dir.tensorboard(process), now())?;
        Ok(Self { out: BufWriter::new(f), events, process: process.to_string(), live: None })
    }

    /// Also sends every record, and heartbeats, on the run's `arcrl/metrics` service.
    pub fn go_live(&mut self, transport: &Transport) -> Result<(), TransportError> {
        let publisher = transport.metrics_publisher()?;
        send_metrics(&publisher, MetricsHeader::HEARTBEAT, self.process.as_bytes())?;
        self.live = Some(Live { publisher, last_sent: Instant::now() });
        Ok(())
    }

    /// Sends a heartbeat if nothing was sent for [`HEARTBEAT_PERIOD`]; cheap to call every loop.
    pub fn beat(&mut self) {
        if let Some(l) = &mut self.live {
            if l.last_sent.elapsed() >= HEARTBEAT_PERIOD {
                // Monitoring is best effort: a failed send must not stop the process.
                let _ = send_metrics(&l.publisher, MetricsHeader::HEARTBEAT, self.process.as_bytes());
                l.last_sent = Instant::now();
            }
        }
    }

    /// Writes one record; `fields` are the named scalars (non-finite floats become null).
    pub fn write(&mut self, kind: &str, step: u64, fields: Map<String, Value>) -> std::io::Result<()> {
        let time = now();
        for (name, v) in &fields {
            let x = match v {
                Value::Number(n) => n.as_f64(),
                Value::Bool(b) => Some(*b as u8 as f64),
                _ => None,
            };
            if let Some(x) = x.filter(|x| x.is_finite()) {
                self.events.scalar(&format!("{kind}/{name}"), step, x as f32, time)?;
            }
        }
        self.events.flush()?;
        let rec = Record { process: self.process.clone(), kind: kind.into(), step, time, fields };
        let line = serde_json::to_vec(&rec)?;
        self.out.write_all(&line)?;
        self.out.write_all(b"\n")?;
        self.out.flush()?;
        if let Some(l) = &mut self.live {
            let _ = send_metrics(&l.publisher, MetricsHeader::RECORD, &line);
            l.last_sent = Instant::now();
        }
        Ok(())
    }

    /// Appends a record another process made (a remote host's, carried by the bridge) as it is,
    /// and sends it live; and, for a `heartbeat` of such a process, only sends it live.
    pub fn relay(&mut self, rec: &Record) -> std::io::Result<()> {
        let line = serde_json::to_vec(rec)?;
        self.out.write_all(&line)?;
        self.out.write_all(b"\n")?;
        self.out.flush()?;
        if let Some(l) = &mut self.live {
            let _ = send_metrics(&l.publisher, MetricsHeader::RECORD, &line);
        }
        Ok(())
    }

    /// Sends a heartbeat on behalf of the process `name` (a remote host's, carried by the bridge).
    pub fn relay_heartbeat(&mut self, name: &str) {
        if let Some(l) = &mut self.live {
            let _ = send_metrics(&l.publisher, MetricsHeader::HEARTBEAT, name.as_bytes());
        }
    }
}

/// Says in a process's metrics what it is waiting for once a wait has lasted
/// [`Waiting::FIRST_REPORT`], then every [`Waiting::REPEAT`]: a `waiting` record with `on` (what it
/// waits for), `waited_s` and the caller's details. `arcrl up` and `arcrl monitor` show the newest
/// one of each process when a run stops making progress.
#[derive(Debug, Default)]
pub struct Waiting {
    since: Option<Instant>,
    reported: Option<Instant>,
    reports: u64,
}

impl Waiting {
    /// How long a wait lasts before it is first reported.
    pub const FIRST_REPORT: Duration = Duration::from_secs(10);
    /// How often a wait that goes on is reported again.
    pub const REPEAT: Duration = Duration::from_secs(30);

    /// One more moment of waiting `on` something; writes a record when one is due.
    pub fn still(&mut self, metrics: &mut MetricsWriter, on: &str, details: Value) -> std::io::Result<()> {
        let now = Instant::now();
        let since = *self.since.get_or_insert(now);
        let due = match self.reported {
            None => now - since >= Self::FIRST_REPORT,
            Some(t) => now - t >= Self::REPEAT,
        };
        if due {
            let mut f = fields(details);
            f.insert("on".into(), on.into());
            f.insert("waited_s".into(), (now - since).as_secs_f64().into());
            metrics.write("waiting", self.reports, f)?;
            self.reports += 1;
            self.reported = Some(now);
        }
        Ok(())
    }

    /// The wait is over.
    pub fn over(&mut self) {
        self.since = None;
        self.reported = None;
    }
}
