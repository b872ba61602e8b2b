//! The refit worker: a thread that owns the representation while it refits, so the main loop
//! goes on ingesting rollouts and policies (and never blocks on a refit). The main thread sends
//! a [`Job`] (the representation, a dataset snapshot, the newest policy, the refit random
//! stream) and gets everything back in a [`Done`].

use crate::dataset::{Dataset, Split};
use crate::methods::{PolicyRef, RefitReport, Representation};
use crate::psi::{fit_psi, Psi};
use anyhow::Result;
use arcrl_shared::nn::Policy;
use arcrl_shared::repr::ReprConfig;
use arcrl_shared::rng::Rng;
use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

/// A policy as the learner published it, shared between the main loop and a refit.
pub struct PolicySnapshot {
    /// Its shape.
    pub shape: Policy,
    /// Its parameters.
    pub params: Vec<f32>,
    /// The learner's version of it.
    pub version: u64,
}

/// One refit to run.
pub struct Job {
    /// The representation, moved to the worker for the refit.
    pub repr: Box<dyn Representation>,
    /// The data to refit on (a snapshot: the main loop goes on ingesting).
    pub data: Dataset,
    /// The newest policy, if one has arrived (ARC needs it).
    pub policy: Option<Arc<PolicySnapshot>>,
    /// The refit random stream, moved along with the representation.
    pub rng: Rng,
    /// Fit the decoder ψ of the refitted φ after the refit: its config, Adam steps and the
    /// previous ψ to start from (None = no ψ).
    pub psi: Option<PsiJob>,
}

/// The decoder fit that follows a refit.
pub struct PsiJob {
    /// The representation's config (ψ's shape follows it).
    pub cfg: ReprConfig,
    /// Adam steps.
    pub steps: usize,
    /// The previous ψ's parameters, to warm-start from.
    pub init: Option<Vec<f32>>,
    /// ψ's own minibatch stream, so that φ's refit stream is the same with or without ψ.
    pub rng: Rng,
}

/// A finished refit: the representation and the random stream come back with its result.
pub struct Done {
    /// The refitted representation.
    pub repr: Box<dyn Representation>,
    /// Its losses.
    pub report: RefitReport,
    /// Wall-clock seconds the refit took, ψ's fit included.
    pub seconds: f64,
    /// Of those, the seconds of ψ's fit.
    pub psi_seconds: f64,
    /// Version of the policy it used (0 without one).
    pub policy_version: u64,
    /// The refit random stream, advanced by the refit.
    pub rng: Rng,
    /// The decoder ψ of the refitted φ, when the job asked for it.
    pub psi: Option<Psi>,
}

/// The refit thread and its two channels.
pub struct RefitWorker {
    jobs: Option<mpsc::Sender<Job>>,
    done: mpsc::Receiver<Done>,
    thread: Option<JoinHandle<()>>,
}

/// Lowers the calling thread's scheduling priority to `nice` (Linux: niceness is per thread).
fn set_thread_nice(nice: i32) -> Result<()> {
    if nice == 0 {
        return Ok(());
    }
    // SAFETY: setpriority only reads its integer arguments; `who = 0` is the calling thread.
    let rc = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
    if rc != 0 {
        anyhow::bail!("setpriority({nice}) for the refit thread: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

impl RefitWorker {
    /// Starts the thread; it waits for jobs. The refit and its own rayon pool run at niceness
    /// `nice` (`repr.refit_nice`), so that on a busy machine they take only the cycles the actors
    /// and the learner leave; the φ request service keeps the process's priority.
    pub fn spawn(nice: i32) -> Result<Self> {
        let (job_tx, job_rx) = mpsc::channel::<Job>();
        let (done_tx, done_rx) = mpsc::channel::<Done>();
        let pool = rayon::ThreadPoolBuilder::new()
            .thread_name(|i| format!("refit-{i}"))
            .start_handler(move |_| {
                if let Err(e) = set_thread_nice(nice) {
                    eprintln!("repserver: {e:#}");
                }
            })
            .build()?;
        let thread = std::thread::Builder::new().name("refit".into()).spawn(move || {
            if let Err(e) = set_thread_nice(nice) {
                eprintln!("repserver: {e:#}");
            }
            for job in job_rx {
                if done_tx.send(pool.install(|| run(job))).is_err() {
                    break;
                }
            }
        })?;
        Ok(Self { jobs: Some(job_tx), done: done_rx, thread: Some(thread) })
    }

    /// Hands `job` to the thread.
    pub fn submit(&self, job: Job) -> Result<()> {
        let jobs = self.jobs.as_ref().expect("jobs are submitted before the worker is closed");
        jobs.send(job).map_err(|_| anyhow::anyhow!("the refit worker stopped"))
    }

    /// The finished refit, if one is waiting.
    pub fn try_done(&self) -> Option<Done> {
        self.done.try_recv().ok()
    }

    /// Takes no more jobs: the thread ends after the refit it is running, if any.
    pub fn close(&mut self) {
        self.jobs = None;
    }

    /// Waits for the thread to end (after [`RefitWorker::close`]).
    pub fn join(mut self) {
        self.close();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Runs one refit, timing it.
fn run(mut job: Job) -> Done {
    let start = Instant::now();
    let policy = job.policy.as_ref().map(|p| PolicyRef { policy: &p.shape, params: &p.params });
    let report = job.repr.refit(&job.data, policy, &mut job.rng);
    let psi_start = Instant::now();
    let psi = job.psi.take().filter(|_| job.data.has(Split::Train)).map(|mut p| {
        let (train, held_out) = (job.data.all_states(Split::Train), job.data.all_states(Split::HeldOut));
        let phi = (job.repr.encoder(), job.repr.params());
        fit_psi(phi, &p.cfg, p.init.as_deref(), &train, &held_out, p.steps, 256, &mut p.rng)
    });
    Done {
        psi,
        psi_seconds: psi_start.elapsed().as_secs_f64(),
        repr: job.repr,
        report,
        seconds: start.elapsed().as_secs_f64(),
        policy_version: job.policy.as_ref().map_or(0, |p| p.version),
        rng: job.rng,
    }
}

#[cfg(test)]
mod tests {
    use super::set_thread_nice;

    #[test]
    fn niceness_is_set_for_the_calling_thread_only() {
        // SAFETY: getpriority reads integers only; `who = 0` is the calling thread.
        let own = || unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        let before = own();
        let inside = std::thread::spawn(move || {
            set_thread_nice(before + 5).unwrap();
            // SAFETY: as above.
            unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }
        })
        .join()
        .unwrap();
        assert_eq!(inside, before + 5);
        assert_eq!(own(), before, "the spawning thread keeps its priority");
    }
}
