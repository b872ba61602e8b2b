//! The exit statuses of arcrl's processes, in one place: what `arcrl up`'s supervisor reads from
//! a child it started, and what a user's shell sees from `arcrl up` itself.

use crate::nn::checkpoint::refused_write_in;

/// A process that stops because the file system refuses its checkpoint (full, over quota,
/// read-only, not writable): restarting it would only fail the same way, so `arcrl up` stops the
/// run instead and says how to resume it (`EX_IOERR` of sysexits.h).
pub const CANNOT_CHECKPOINT: i32 = 74;

/// `arcrl up` stopped by SIGINT or SIGTERM, every process stopped cleanly and the run resumable
/// (128 + SIGINT, what a shell reports for Ctrl-C).
pub const INTERRUPTED: i32 = 130;

/// `result` unchanged, unless it failed by a [refused checkpoint write](refused_write_in): then
/// the error is printed on one line (its whole chain, for the supervisor to quote) and the
/// process exits with [`CANNOT_CHECKPOINT`]. For the `main` of a supervised process (learner,
/// representation server).
pub fn exit_if_refused_write<E>(result: Result<(), E>) -> Result<(), E>
where
    E: std::fmt::Display + AsRef<dyn std::error::Error + 'static>,
{
    if let Err(e) = &result {
        if refused_write_in(e.as_ref()) {
            eprintln!("Error: {e:#}");
            std::process::exit(CANNOT_CHECKPOINT);
        }
    }
    result
}
