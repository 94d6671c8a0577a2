//! `cosma bench bus`: the cluster transport's own throughput against a
//! running nats-server: states published (each acknowledged by the
//! stream), taken from the work queue and acked, latents written to their
//! bucket. These per-state costs are what a projection of the cluster to
//! N nodes starts from: a worker's state costs its encode plus these.
//!
//! Everything goes under a prefix of its own (`bench<pid>`), so a real
//! cluster's streams and buckets are not touched; against a server of
//! one's own the bench's streams stay behind (`deploy/nats/bench.sh`
//! starts a throwaway server for it).

use anyhow::{bail, Context, Result};
use cosma::cluster::{Bus, Location, StateMessage, Stored};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// `cosma bench bus`.
#[derive(Debug, clap::Args)]
pub struct BenchBusArgs {
    /// The server, e.g. nats://127.0.0.1:4222 (JetStream enabled).
    #[arg(long)]
    pub url: String,
    /// States published, taken and written.
    #[arg(long, default_value_t = 5000, value_parser = clap::value_parser!(u32).range(1..))]
    pub states: u32,
    /// States published first one at a time, for the latency of one.
    #[arg(long, default_value_t = 500)]
    pub serial: u32,
    /// Publications and writes in flight at once.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub window: u32,
    /// Consumers taking from the work queue at once (each its own
    /// connection, as workers on separate nodes would be).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub consumers: u32,
    /// Bytes of one state's latents (the default: 115 patches x 10 x f32,
    /// a horse step).
    #[arg(long, default_value_t = 4600, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub latent_bytes: u32,
}

/// Runs `cosma bench bus`.
pub fn bench_bus(args: &BenchBusArgs) -> Result<()> {
    if args.serial > args.states {
        bail!("--serial {} is more than --states {}", args.serial, args.states);
    }
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(run(args))
}

/// A state of the bench's one component, a mesh file per step.
fn state(step: u32) -> StateMessage {
    StateMessage {
        component: "rail".into(),
        run: format!("run-{:03}", step / 100),
        step,
        path: format!("/shared/bench/run-{:03}/rail/step-{step:05}.obj", step / 100),
        location: Location::Bytes { offset: 0, len: 1_000_000 },
        size: 1_000_000,
    }
}

async fn run(args: &BenchBusArgs) -> Result<()> {
    let toml = format!(
        "[cluster]\nservers = [{:?}]\nprefix = \"bench{}\"\nack_wait_ms = 60000\n",
        args.url,
        std::process::id()
    );
    let settings = cosma::config::Config::from_toml_str(&toml, "bench bus settings")
        .context("--url")?
        .cluster
        .context("the bench's [cluster] section")?;
    let bus = Arc::new(Bus::connect(&settings).await.with_context(|| format!("connecting to {}", args.url))?);
    println!("bus: {} states against {}, stream {}", args.states, args.url, bus.names().stream);

    // One at a time: a publication's round trip to the stream's ack.
    let mut one = Vec::with_capacity(args.serial as usize);
    for step in 0..args.serial {
        let t = Instant::now();
        bus.publish_state(&state(step)).await?;
        one.push(t.elapsed());
    }
    if !one.is_empty() {
        one.sort();
        let at = |q: f64| ms(one[((one.len() - 1) as f64 * q).round() as usize]);
        println!("  publish one at a time: p50 {:.3} ms, p99 {:.3} ms ({} states)", at(0.5), at(0.99), one.len());
    }
    // The rest with a window in flight.
    let rest = args.serial..args.states;
    let secs = windowed(rest.clone(), args.window, |step| {
        let bus = bus.clone();
        async move { Ok(bus.publish_state(&state(step)).await.map(|_| ())?) }
    })
    .await?;
    if !rest.is_empty() {
        println!(
            "  publish, {} in flight: {:.0} states/s ({:.1} us a state)",
            args.window,
            rest.len() as f64 / secs,
            secs * 1e6 / rest.len() as f64
        );
    }

    // Take and ack, consumers on connections of their own.
    let t = Instant::now();
    let mut takers = tokio::task::JoinSet::new();
    for _ in 0..args.consumers {
        let settings = settings.clone();
        takers.spawn(async move {
            let bus = Bus::connect(&settings).await?;
            let queue = bus.work_queue().await?;
            let mut taken = 0u64;
            // The queue is full: a wait this long means it is empty.
            while let Some(d) = queue.next(Duration::from_millis(1000)).await? {
                d.ack().await?;
                taken += 1;
            }
            anyhow::Ok(taken)
        });
    }
    let mut taken = 0;
    while let Some(r) = takers.join_next().await {
        taken += r??;
    }
    // The last consumer's empty wait is not work.
    let secs = (t.elapsed().as_secs_f64() - 1.0).max(1e-3);
    if taken != u64::from(args.states) {
        bail!("{taken} states taken, {} were published", args.states);
    }
    println!(
        "  take + ack, {} consumers: {:.0} states/s ({:.1} us a state)",
        args.consumers,
        taken as f64 / secs,
        secs * 1e6 / taken as f64
    );

    // Latents, each under its own key, created once.
    let latents: Arc<Vec<u8>> = Arc::new((0..args.latent_bytes).map(|i| (i % 251) as u8).collect());
    let secs = windowed(0..args.states, args.window, |step| {
        let (bus, latents) = (bus.clone(), latents.clone());
        async move {
            let s = state(step);
            match bus.put_latents(&s.component, &s.run, s.step, &latents).await? {
                Stored::New { .. } => Ok(()),
                Stored::AlreadyThere { .. } => Err(anyhow::anyhow!("latents of step {step} were there already")),
            }
        }
    })
    .await?;
    println!(
        "  latents of {} B, {} in flight: {:.0} writes/s, {:.1} MB/s ({:.1} us a state)",
        args.latent_bytes,
        args.window,
        f64::from(args.states) / secs,
        f64::from(args.states) * f64::from(args.latent_bytes) / secs / 1e6,
        secs * 1e6 / f64::from(args.states)
    );
    Ok(())
}

/// Runs `job(step)` for every step, `window` of them in flight at once;
/// the seconds it took, or the first error.
async fn windowed<F, Fut>(steps: std::ops::Range<u32>, window: u32, job: F) -> Result<f64>
where
    F: Fn(u32) -> Fut,
    Fut: std::future::Future<Output = Result<()>> + Send + 'static,
{
    let t = Instant::now();
    let mut set = tokio::task::JoinSet::new();
    for step in steps {
        while set.len() >= window as usize {
            set.join_next().await.context("a job in flight")???;
        }
        set.spawn(job(step));
    }
    while let Some(r) = set.join_next().await {
        r??;
    }
    Ok(t.elapsed().as_secs_f64())
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}
