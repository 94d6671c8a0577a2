//! `cosma retemplate COMPONENT --run R --step S [--config FILE] [--json]`:
//! replaces a component's template by its mesh at step S of run R and
//! keeps its runs ([`cosma::daemon::retemplate`]), on a store that no
//! daemon holds. A running daemon holds its store: then the same is asked
//! of it with `POST /components/{c}/remesh`.

use anyhow::{anyhow, Context, Result};
use cosma::daemon::retemplate::{retemplate, RetemplateOptions};
use cosma::model::train::load_model;
use cosma::store::{Store, StoreError};
use std::path::PathBuf;

/// The component and the step whose mesh becomes its template.
#[derive(Debug, clap::Args)]
pub struct RetemplateArgs {
    /// The component (as `/components` lists it).
    pub component: String,
    /// The run whose step becomes the template.
    #[arg(long)]
    pub run: String,
    /// The step (a mesh file's number, a d3plot state's index from 0).
    #[arg(long)]
    pub step: u64,
    /// The daemon's configuration: its store, model, `[remesh]`, `[parts]`,
    /// `[analysis]` and watched roots (default: as `cosma serve`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `cosma retemplate`.
pub fn run(args: &RetemplateArgs) -> Result<()> {
    let (cfg, origin) = super::serve::load_config(args.config.as_deref())?;
    let store = Store::open(&cfg.store.path).map_err(|e| match e {
        StoreError::Locked { .. } => anyhow!(
            "{e}. A running daemon holds its store: ask it instead, with `cosma query remesh {} --run {} --step {}` \
             (POST /components/{}/remesh to its API at http.address {})",
            args.component,
            args.run,
            args.step,
            args.component,
            cfg.http.address
        ),
        e => anyhow!(e),
    })?;
    let (model, _, _) = load_model(&cfg.model.path, cfg.model.threads.max(1))
        .with_context(|| format!("loading the model {} ({origin})", cfg.model.path.display()))?;
    let opts = RetemplateOptions::from_config(&cfg);
    let r = retemplate(&store, &model, &opts, &args.component, &args.run, args.step)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "{}: new template from step {} of run {} ({}): {} patches, remeshed in {:.1} s",
        r.component,
        r.step,
        r.run,
        r.reference.display(),
        r.patches,
        r.remesh_seconds
    );
    println!(
        "  {} stored steps encoded again ({} other connectivities mapped), {} dropped",
        r.reencoded, r.variants, r.dropped
    );
    for d in &r.dropped_first {
        println!("    dropped {} step {}: {}", d.run, d.step, d.error);
    }
    match (&r.branches, &r.analysis_error) {
        (_, Some(e)) => println!("  analysis not recomputed: {e}"),
        (Some(b), None) => println!("  analysis recomputed: {b} branch(es)"),
        (None, None) => println!("  no analysis yet (too few finished runs)"),
    }
    println!("  steps that failed against the old template are read again by the next `cosma serve`");
    println!("done in {:.1} s", r.seconds);
    Ok(())
}
