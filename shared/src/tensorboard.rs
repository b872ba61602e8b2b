//! TensorBoard event files (`events.out.tfevents.*`), written directly so users can open a run
//! with the tool they already use, without TensorFlow or protobuf crates.
//!
//! The format: a sequence of records `len: u64 LE | masked_crc32c(len): u32 | data | masked_crc32c(data): u32`,
//! each `data` a serialized `tensorflow.Event` protobuf. The first event carries
//! `file_version = "brain.Event:2"`; each scalar is an event with `wall_time`, `step` and a
//! `Summary` holding one `Value { tag, simple_value }`. Only those few fields are encoded, by hand.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// CRC-32C (Castagnoli), the checksum TensorBoard's record format uses.
pub fn crc32c(data: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 { 0x82F6_3B78 ^ (c >> 1) } else { c >> 1 };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    let mut crc = !0u32;
    for &b in data {
        crc = TABLE[((crc ^ b as u32) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// The record format's masked CRC (a CRC of data containing CRCs stays well distributed).
pub fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xa282_ead8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn bytes_field(field: u32, data: &[u8], out: &mut Vec<u8>) {
    varint(((field << 3) | 2) as u64, out);
    varint(data.len() as u64, out);
    out.extend_from_slice(data);
}

/// `Event { wall_time = 1, step = 2, file_version = 3 | summary = 5 }`.
fn event(wall_time: f64, step: u64, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut e = vec![0x09]; // field 1, 64-bit
    e.extend_from_slice(&wall_time.to_le_bytes());
    e.push(0x10); // field 2, varint
    varint(step, &mut e);
    body(&mut e);
    e
}

/// The protobuf bytes of a scalar event (exposed for tests that decode it).
pub fn scalar_event(wall_time: f64, step: u64, tag: &str, value: f32) -> Vec<u8> {
    event(wall_time, step, |e| {
        let mut v = Vec::new();
        bytes_field(1, tag.as_bytes(), &mut v); // Value.tag
        v.push(0x15); // Value.simple_value: field 2, 32-bit
        v.extend_from_slice(&value.to_le_bytes());
        let mut summary = Vec::new();
        bytes_field(1, &v, &mut summary); // Summary.value
        bytes_field(5, &summary, e); // Event.summary
    })
}

/// Appends scalar events to one event file.
pub struct EventWriter {
    out: BufWriter<File>,
    path: PathBuf,
}

impl EventWriter {
    /// Creates `dir/events.out.tfevents.<unix time>.<host>.<pid>` and writes its version event.
    pub fn create(dir: &Path, wall_time: f64) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        let host = host.trim();
        let name = format!(
            "events.out.tfevents.{}.{}.{}",
            wall_time as u64,
            if host.is_empty() { "localhost" } else { host },
            std::process::id()
        );
        let path = dir.join(name);
        let mut w = Self { out: BufWriter::new(File::create(&path)?), path };
        w.record(&event(wall_time, 0, |e| bytes_field(3, b"brain.Event:2", e)))?;
        w.out.flush()?;
        Ok(w)
    }

    /// The file written to.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.out.write_all(&len)?;
        self.out.write_all(&masked_crc(&len).to_le_bytes())?;
        self.out.write_all(data)?;
        self.out.write_all(&masked_crc(data).to_le_bytes())
    }

    /// Writes one scalar (not flushed: call [`EventWriter::flush`] after a group).
    pub fn scalar(&mut self, tag: &str, step: u64, value: f32, wall_time: f64) -> std::io::Result<()> {
        self.record(&scalar_event(wall_time, step, tag, value))
    }

    /// Flushes what was written to the file.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// Reads back the records of an event file, checking both CRCs of each (for tests and tools).
pub fn read_records(path: &Path) -> Result<Vec<Vec<u8>>, String> {
    let data = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out = Vec::new();
    let mut at = 0;
    while at < data.len() {
        let head = data.get(at..at + 12).ok_or("truncated record header")?;
        let len_bytes = &head[..8];
        let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
        if u32::from_le_bytes(head[8..12].try_into().unwrap()) != masked_crc(len_bytes) {
            return Err(format!("bad length CRC at byte {at}"));
        }
        let body = data.get(at + 12..at + 12 + len).ok_or("truncated record")?;
        let crc = data.get(at + 12 + len..at + 16 + len).ok_or("truncated record CRC")?;
        if u32::from_le_bytes(crc.try_into().unwrap()) != masked_crc(body) {
            return Err(format!("bad data CRC at byte {at}"));
        }
        out.push(body.to_vec());
        at += 16 + len;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn scalar_event_encodes_tag_step_and_value() {
        let e = scalar_event(1.5, 300, "learner/kl", 0.25);
        // wall_time, then step 300 as a varint (0xac 0x02), then the summary.
        assert_eq!(&e[..9], &[0x09, 0, 0, 0, 0, 0, 0, 0xf8, 0x3f]);
        assert_eq!(&e[9..12], &[0x10, 0xac, 0x02]);
        let tail: Vec<u8> = [b"learner/kl".as_slice(), &[0x15], &0.25f32.to_le_bytes()].concat();
        assert!(e.ends_with(&tail));
    }

    #[test]
    fn written_records_read_back_with_valid_crcs() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path(), 100.0).unwrap();
        w.scalar("a/b", 1, 2.0, 101.0).unwrap();
        w.scalar("a/b", 2, 3.0, 102.0).unwrap();
        w.flush().unwrap();
        let recs = read_records(w.path()).unwrap();
        assert_eq!(recs.len(), 3);
        assert!(recs[0].ends_with(b"brain.Event:2"));
        assert_eq!(recs[2], scalar_event(102.0, 2, "a/b", 3.0));
    }
}
