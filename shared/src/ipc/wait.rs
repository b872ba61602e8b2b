//! Blocking waits on an event service: a WaitSet, so an idle process burns no core.

use super::transport::TransportError;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use std::time::Duration;

/// A WaitSet on one listener: blocks without spinning until an event, a timeout, or a signal.
pub struct Waiter {
    waitset: WaitSet<ipc::Service>,
    listener: Listener<ipc::Service>,
}

/// Why [`Waiter::wait`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// At least one notification arrived (all drained).
    Event,
    /// Nothing arrived within the timeout.
    Timeout,
    /// SIGINT/SIGTERM: the process should stop.
    Terminate,
}

impl Waiter {
    /// Waits on notifications of `listener`.
    pub fn new(listener: Listener<ipc::Service>) -> Result<Self, TransportError> {
        let waitset = tr!(WaitSetBuilder::new().create::<ipc::Service>(), "waitset")?;
        Ok(Self { waitset, listener })
    }

    /// Blocks until a notification, `timeout`, or a termination request.
    pub fn wait(&self, timeout: Duration) -> Result<Wake, TransportError> {
        // Drain first: a notification sent before the WaitSet attaches would otherwise be lost
        // (iceoryx2 wakes a WaitSet only for events that arrive while it is attached).
        let mut got = false;
        tr!(self.listener.try_wait(|_| got = true), "listener")?;
        if got {
            return Ok(Wake::Event);
        }
        let guard = tr!(self.waitset.attach_notification(&self.listener), "waitset attach")?;
        let mut woke = false;
        let result = tr!(
            self.waitset.wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(&guard) {
                        woke = true;
                    }
                    CallbackProgression::Continue
                },
                timeout,
            ),
            "waitset wait"
        )?;
        drop(guard);
        // Always drain: a pending notification left in the listener makes the next wait return at once.
        tr!(self.listener.try_wait(|_| woke = true), "listener")?;
        Ok(match result {
            WaitSetRunResult::TerminationRequest => Wake::Terminate,
            // `Interrupt` is any signal ending the wait early (SIGCONT after a stop, SIGCHLD):
            // not a request to stop. A SIGINT/SIGTERM is one, and the next wait returns it.
            _ if woke => Wake::Event,
            _ => Wake::Timeout,
        })
    }
}
