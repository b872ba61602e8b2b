//! Reading `metrics.jsonl` back: one typed [`Record`] a line, all at once ([`read_records`]) or
//! as the file grows ([`Tail`]).

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

/// One line of `metrics.jsonl`: who wrote it, what it is, when, and its named fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// The writing process (`learner`, `actor-0`, `repserver`, `up`, ...).
    pub process: String,
    /// What the record is (`iteration`, `batch`, `refit`, `spawn`, `restart`, ...).
    pub kind: String,
    /// The step it belongs to (iteration, batch sequence number, refit version).
    pub step: u64,
    /// Wall-clock time it was written (seconds since the Unix epoch).
    pub time: f64,
    /// Its named values.
    #[serde(flatten)]
    pub fields: Map<String, Value>,
}

static NULL: Value = Value::Null;

impl Record {
    /// Whether `process` wrote this record of `kind`.
    pub fn is(&self, process: &str, kind: &str) -> bool {
        self.process == process && self.kind == kind
    }

    /// The field `name`, or `null` if it is absent.
    pub fn get(&self, name: &str) -> &Value {
        self.fields.get(name).unwrap_or(&NULL)
    }

    /// The field `name` as a number, if it is one.
    pub fn f64(&self, name: &str) -> Option<f64> {
        self.get(name).as_f64()
    }

    /// The field `name` as an unsigned integer, if it is one.
    pub fn u64(&self, name: &str) -> Option<u64> {
        self.get(name).as_u64()
    }

    /// The field `name` as text, if it is text.
    pub fn str(&self, name: &str) -> Option<&str> {
        self.get(name).as_str()
    }

    /// Parses one line; `None` for a line that is not a record (e.g. one cut short by a crash).
    pub fn parse(line: &str) -> Option<Self> {
        serde_json::from_str(line).ok()
    }
}

/// Every record of the metrics file at `path` (none if it does not exist); lines that are not
/// records are skipped.
pub fn read_records(path: &Path) -> Vec<Record> {
    let mut tail = Tail::default();
    tail.read(path)
}

/// Reads a growing `metrics.jsonl` incrementally: each call returns the records completed since
/// the last one, keeping a line still being written for the next call.
#[derive(Debug, Default)]
pub struct Tail {
    offset: u64,
    partial: String,
}

impl Tail {
    /// The records appended to `path` since the last call.
    pub fn read(&mut self, path: &Path) -> Vec<Record> {
        let mut out = Vec::new();
        let Ok(mut f) = File::open(path) else { return out };
        if f.seek(SeekFrom::Start(self.offset)).is_err() {
            return out;
        }
        let mut buf = Vec::new();
        if let Ok(n) = f.read_to_end(&mut buf) {
            self.offset += n as u64;
        }
        self.partial.push_str(&String::from_utf8_lossy(&buf));
        while let Some(i) = self.partial.find('\n') {
            let line: String = self.partial.drain(..=i).collect();
            out.extend(Record::parse(&line));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tail_returns_each_complete_line_once_and_keeps_a_partial_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.jsonl");
        let line = |step: u64| {
            format!("{{\"process\":\"learner\",\"kind\":\"iteration\",\"step\":{step},\"time\":1.5,\"kl\":0.01}}\n")
        };
        std::fs::write(&path, format!("{}{}", line(1), &line(2)[..10])).unwrap();
        let mut tail = Tail::default();
        let first = tail.read(&path);
        assert_eq!(first.len(), 1);
        assert!(first[0].is("learner", "iteration"));
        assert_eq!(first[0].f64("kl"), Some(0.01));
        assert_eq!(first[0].get("absent"), &Value::Null);
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(&line(2).as_bytes()[10..]).unwrap();
        f.write_all(b"not json\n").unwrap();
        let second = tail.read(&path);
        assert_eq!(second.iter().map(|r| r.step).collect::<Vec<_>>(), vec![2]);
        assert!(tail.read(&path).is_empty());
        assert_eq!(read_records(&path).len(), 2);
    }
}
