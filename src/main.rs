//! The `cosma` binary: parses arguments and calls the library.

use clap::Parser;

mod cli;

fn main() -> std::process::ExitCode {
    // candle's CPU thread pool spins while it waits; cosma's network (the
    // engine) brings its own threads and candle only holds the parameters
    // and runs the test oracle, so one thread serves it best. Set before
    // any candle call; a user's own CANDLE_NUM_THREADS wins.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    tune_allocator();
    let cli = cli::Cli::parse();
    if !matches!(cli.command, cli::Command::Serve(_) | cli::Command::Demo(_)) {
        restore_sigpipe();
    }
    match cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cosma: {}", user_message(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The error and its causes, joined by ": ". The library's errors name
/// their cause in their own message, so a cause whose text the message
/// above it already contains is left out (`{:#}` said every such cause
/// twice: "models/x.json: No such file or directory (os error 2): No such
/// file or directory (os error 2)").
fn user_message(e: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain() {
        let m = cause.to_string();
        if parts.last().is_some_and(|above| above.contains(&m)) {
            continue;
        }
        parts.push(m);
    }
    parts.join(": ")
}

/// Rust ignores SIGPIPE, so `println!` into a closed pipe (`cosma query …
/// | head`) panicked with "failed printing to stdout: Broken pipe". A
/// command that prints ends quietly instead, as any Unix tool: killed by
/// SIGPIPE (status 141 in a shell). Not for the daemon and the demo, which
/// serve HTTP connections and webhooks and must outlive a closed peer.
fn restore_sigpipe() {
    #[cfg(unix)]
    // SAFETY: resets one signal's disposition to the default; called
    // before any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Training and encoding allocate and free buffers of megabytes per layer
/// and batch. glibc serves those with mmap and unmaps them on free, so every
/// batch paid page faults and zero-filling again (a sixth of training time).
/// Keeping them on the heap lets freed buffers be reused.
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator thresholds; called before any
    // other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
