//! `models` and `download`: the Hugging Face cache (shared with Python's huggingface_hub)
//! and downloads into it, through `tc3r-hub`.

use std::io::{IsTerminal, Write};

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::HumanBytes;
use tc3r_hub::{Hub, HubRef, IndicatifProgress, NoProgress, Progress, RepoId};

/// `trackcraft3r models`.
#[derive(Args)]
pub(crate) struct ModelsArgs {
    /// Only this repository (org/name).
    repo: Option<String>,
    /// Do not open weight files to read their dtypes.
    #[arg(long)]
    no_dtype: bool,
}

/// `trackcraft3r download`.
#[derive(Args)]
pub(crate) struct DownloadArgs {
    /// The repository: org/name, or org/name[@revision][:file] for one file.
    repo: String,
    /// Branch, tag or commit (default main).
    #[arg(long)]
    revision: Option<String>,
    /// Only the files matching these glob patterns (repeat the flag; `*` crosses `/`),
    /// e.g. --include '*.safetensors' --include config.json.
    #[arg(long)]
    include: Vec<String>,
    /// Use the cache only (as HF_HUB_OFFLINE=1): check that the files are there.
    #[arg(long)]
    offline: bool,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

/// Every file of every model in the cache: repository, revision, file, size, dtype.
pub(crate) fn models(a: ModelsArgs) -> Result<()> {
    let hub = Hub::from_env()?;
    let repo = a.repo.as_deref().map(RepoId::parse).transpose()?;
    let files = hub.cache().list(repo.as_ref(), !a.no_dtype)?;
    let root = hub.cache().root().display().to_string();
    if files.is_empty() {
        println!("no models in the cache {root}");
        return Ok(());
    }
    let rows: Vec<[String; 5]> = files
        .iter()
        .map(|f| {
            [
                f.repo.to_string(),
                f.revision_label(),
                f.file.clone(),
                f.size
                    .map(|s| HumanBytes(s).to_string())
                    .unwrap_or_else(|| "missing".into()),
                f.dtypes.as_ref().map(|d| d.to_string()).unwrap_or_else(|| "-".into()),
            ]
        })
        .collect();
    let head = ["REPO", "REVISION", "FILE", "SIZE", "DTYPE"].map(String::from);
    let mut w = [0usize; 5];
    for r in std::iter::once(&head).chain(&rows) {
        for (i, c) in r.iter().enumerate() {
            w[i] = w[i].max(c.chars().count());
        }
    }
    let mut out = std::io::stdout().lock();
    writeln!(out, "cache: {root}")?;
    for r in std::iter::once(&head).chain(&rows) {
        writeln!(
            out,
            "{:<a$}  {:<b$}  {:<c$}  {:>d$}  {}",
            r[0],
            r[1],
            r[2],
            r[3],
            r[4],
            a = w[0],
            b = w[1],
            c = w[2],
            d = w[3]
        )?;
    }
    Ok(())
}

/// Downloads a repository (or the files matching `--include`) into the cache.
pub(crate) fn download(a: DownloadArgs) -> Result<()> {
    let r = HubRef::parse(&a.repo)?;
    let revision = match (&a.revision, &r.revision) {
        (Some(x), Some(y)) if x != y => bail!("{}: revision given twice ({y} and --revision {x})", a.repo),
        (Some(x), _) | (None, Some(x)) => x.clone(),
        (None, None) => tc3r_hub::DEFAULT_REVISION.to_string(),
    };
    let mut include = a.include.clone();
    include.extend(r.file.clone());
    let mut hub = Hub::from_env()?;
    if a.offline {
        hub = hub.offline(true);
    }
    let mut bar;
    let mut none = NoProgress;
    let progress: &mut dyn Progress = if a.quiet || !std::io::stderr().is_terminal() {
        &mut none
    } else {
        bar = IndicatifProgress::new();
        &mut bar
    };
    let snap = hub
        .download(&r.repo, &revision, &include, progress)
        .with_context(|| format!("download {}", r.repo))?;
    for f in &snap.files {
        println!("{}", f.display());
    }
    eprintln!(
        "{} @ {}: {} file(s) in {}",
        snap.repo,
        &snap.commit[..snap.commit.len().min(12)],
        snap.files.len(),
        snap.dir.display()
    );
    Ok(())
}
