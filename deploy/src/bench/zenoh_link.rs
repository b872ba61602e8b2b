//! `arcrl bench bridge`: rollout traffic over `arcrl bridge` (spoke → Zenoh → hub) against the
//! learner's own shared memory.

use super::percentiles_us;
use anyhow::Result;
use arcrl_shared::env::make_env;
use std::time::Instant;

/// One path's rollout traffic, as [`BenchCommand::Bridge`](super::BenchCommand::Bridge) measures it.
#[derive(serde::Serialize)]
struct Traffic {
    latency_p50_us: f64,
    latency_p99_us: f64,
    batches_per_s: f64,
    mb_per_s: f64,
}

/// A rollout publisher of benchmark batches of `layout` (fixed payload, sequence numbers as asked).
struct BatchSender {
    publisher: arcrl_shared::ipc::RolloutPublisher,
    ready: arcrl_shared::ipc::EventNotifier,
    layout: arcrl_shared::rollout::RolloutLayout,
    payload: Vec<f32>,
}

impl BatchSender {
    fn new(t: &arcrl_shared::ipc::Transport, layout: arcrl_shared::rollout::RolloutLayout) -> Result<Self> {
        Ok(Self {
            publisher: t.rollout_publisher(layout.len())?,
            ready: t.notifier("arcrl/rollouts/ready")?,
            layout,
            payload: (0..layout.len()).map(|i| (i % 13) as f32 * 0.25).collect(),
        })
    }

    /// Publishes batch `seq` and wakes the subscribers.
    fn send(&self, seq: u64) -> Result<()> {
        use anyhow::anyhow;
        let loan = self.publisher.loan_slice_uninit(self.layout.len()).map_err(|e| anyhow!("loan: {e:?}"))?;
        let mut sample = loan.write_from_slice(&self.payload);
        *sample.user_header_mut() = arcrl_shared::ipc::RolloutHeader::new(1, seq, 0, &self.layout);
        sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
        self.ready.notify().map_err(|e| anyhow!("notify: {e:?}"))?;
        Ok(())
    }
}

/// Sends `n` batches of `layout` on `prefix`'s rollout service from a thread of its own (and
/// node), as fast as back-pressure lets it.
fn send_stream(
    prefix: String,
    layout: arcrl_shared::rollout::RolloutLayout,
    n: usize,
) -> std::thread::JoinHandle<Result<()>> {
    use arcrl_shared::ipc::{Limits, Transport};
    std::thread::spawn(move || {
        let t = Transport::new(&prefix, "bench-sender", Limits { actors: 2 })?;
        let sender = BatchSender::new(&t, layout)?;
        (0..n as u64).try_for_each(|seq| sender.send(seq))
    })
}

pub(super) fn run(json: bool, preset: &str, n: usize) -> Result<()> {
    use anyhow::{anyhow, bail};
    use arcrl_shared::ipc::{Limits, Transport, Waiter};
    use arcrl_shared::rollout::RolloutLayout;
    use std::time::Duration;
    let cfg = arcrl_shared::config::load(preset, &[])?;
    let spec = make_env(&cfg.env, &cfg.env_config)?.spec().clone();
    let layout = RolloutLayout::for_spec(&spec, cfg.envs_per_actor());
    let batch_mb = (4 * layout.len()) as f64 / 1e6;
    let tmp = tempfile::tempdir()?;
    let (learner_side, actor_side) =
        (format!("arcrlbench{}h_", std::process::id()), format!("arcrlbench{}s_", std::process::id()));
    let limits = Limits { actors: 2 };
    // This process holds a node of each prefix for the whole run, as `arcrl up` / `join` would.
    let t_learner = Transport::new(&learner_side, "bench", limits)?;
    let t_actor = Transport::new(&actor_side, "bench", limits)?;
    let subscriber = t_learner.rollout_subscriber()?;
    let waiter = Waiter::new(t_learner.listener("arcrl/rollouts/ready")?)?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let exe = std::env::current_exe()?;
    let bridge = |prefix: &str, dir: &str, extra: &[String]| -> Result<std::process::Child> {
        let mut c = std::process::Command::new(&exe);
        c.args(["bridge", "--config", preset, "--run-dir"]).arg(tmp.path().join(dir));
        for set in
            [format!("pipeline.prefix={}", toml::Value::String(prefix.into())), "pipeline.actors=2".into()]
        {
            c.args(["--set", &set]);
        }
        Ok(c.args(extra).stderr(std::process::Stdio::null()).spawn()?)
    };
    let listen = format!("pipeline.listen={}", toml::Value::String(endpoint.clone()));
    let hub = bridge(&learner_side, "hub", &["--set".into(), listen])?;
    let spoke =
        bridge(&actor_side, "spoke", &["--connect".into(), endpoint, "--run".into(), learner_side.clone()])?;

    // Receives one batch on the learner's side within `timeout`; its seq.
    let receive = |timeout: Duration| -> Result<Option<u64>> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = subscriber.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                if s.payload().len() != layout.len() {
                    bail!("a batch of {} floats arrived, {} were sent", s.payload().len(), layout.len());
                }
                return Ok(Some(s.user_header().seq));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            waiter.wait(left.min(Duration::from_millis(50)))?;
        }
    };
    let measure = |t: &Transport, prefix: &str| -> Result<Traffic> {
        let sender = BatchSender::new(t, layout)?;
        let send = |seq: u64| sender.send(seq);
        // Until the path carries a batch (the bridges connect), then until it is quiet.
        let start = Instant::now();
        loop {
            send(u64::MAX)?;
            if receive(Duration::from_millis(500))?.is_some() {
                break;
            }
            if start.elapsed() > Duration::from_secs(60) {
                bail!("no batch came through {prefix} within 60 s");
            }
        }
        while receive(Duration::from_millis(300))?.is_some() {}
        let mut one_way = Vec::with_capacity(n);
        for seq in 0..n as u64 {
            let t0 = Instant::now();
            send(seq)?;
            match receive(Duration::from_secs(10))? {
                Some(got) if got == seq => one_way.push(t0.elapsed().as_secs_f64()),
                other => bail!("batch {seq} sent, {other:?} received"),
            }
        }
        drop(sender);
        let (p50, p99) = percentiles_us(&mut one_way);
        let t0 = Instant::now();
        let sender = send_stream(prefix.to_string(), layout, n);
        for i in 0..n {
            if receive(Duration::from_secs(10))?.is_none() {
                bail!("the stream stopped after {i} of {n} batches");
            }
        }
        let seconds = t0.elapsed().as_secs_f64();
        sender.join().map_err(|_| anyhow!("sender thread panicked"))??;
        Ok(Traffic {
            latency_p50_us: p50,
            latency_p99_us: p99,
            batches_per_s: n as f64 / seconds,
            mb_per_s: n as f64 * batch_mb / seconds,
        })
    };
    let outcome =
        measure(&t_learner, &learner_side).and_then(|shm| Ok((shm, measure(&t_actor, &actor_side)?)));
    for mut child in [spoke, hub] {
        // SAFETY: SIGTERM to a child this function started; the bridge stops cleanly on it.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let _ = child.wait();
    }
    drop((subscriber, waiter, t_learner, t_actor));
    crate::launch::shm::remove_leftovers(&learner_side);
    crate::launch::shm::remove_leftovers(&actor_side);
    let (shm, bridged) = outcome?;
    let out = serde_json::json!({
        "preset": preset, "batch_mb": batch_mb, "batches": n,
        "shm": shm, "bridge": bridged,
        "throughput_ratio": bridged.batches_per_s / shm.batches_per_s,
        "latency_p50_ratio": bridged.latency_p50_us / shm.latency_p50_us,
    });
    if json {
        println!("{out}");
    } else {
        println!("{preset}: batches of {batch_mb:.3} MB, {n} per measurement");
        println!("{:<22} {:>12} {:>12} {:>12} {:>10}", "path", "p50 µs", "p99 µs", "batches/s", "MB/s");
        for (name, t) in [("shared memory", &shm), ("bridge (Zenoh TCP)", &bridged)] {
            println!(
                "{name:<22} {:>12.0} {:>12.0} {:>12.0} {:>10.0}",
                t.latency_p50_us, t.latency_p99_us, t.batches_per_s, t.mb_per_s
            );
        }
        println!(
            "bridge / shared memory: throughput {:.3}, p50 latency {:.1}×",
            bridged.batches_per_s / shm.batches_per_s,
            bridged.latency_p50_us / shm.latency_p50_us
        );
    }
    Ok(())
}
