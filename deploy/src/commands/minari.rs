//! `stride export --minari` and `stride import --minari`: stride recordings to
//! Minari datasets and back, through `python -m stride_actor.minari_io` in the
//! Python actors' venv (the `minari` package owns its format).
//!
//! Import checks everything before anything is kept: the Python side refuses
//! a dataset it cannot read (naming the dataset, episode and field), and every
//! chunk it produces then goes through the replay's own validation and store
//! rules (shapes, values, δt, sequences). Only when all of them are accepted
//! are they recorded, into a directory beside `--out` that is renamed to it at
//! the end, so a refused dataset leaves nothing a replay could serve.

use std::io::Read as _;
use std::path::Path;
use std::process::{Command, Stdio};

use anyhow::{Context, bail, ensure};
use prost::Message as _;
use stride_proto::ChunkView;
use stride_proto::pb::Chunk;
use stride_replay::config::RecordConfig;
use stride_replay::recorder::Recorder;
use stride_replay::{IngestOutcome, ReplayStore};
use tracing::info;

use crate::cli::{ExportArgs, ImportArgs};
use crate::output::emit;

/// The Python side, with `MINARI_DATASETS_PATH` set when `minari_dir` is given.
fn minari_io(args: &[&str], minari_dir: Option<&Path>) -> anyhow::Result<Command> {
    let python = stride_actor::python::interpreter()?;
    let mut command = Command::new(python);
    command.args(["-m", "stride_actor.minari_io"]).args(args);
    if let Some(dir) = minari_dir {
        command.env("MINARI_DATASETS_PATH", dir);
    }
    Ok(command)
}

/// `stride export --minari NAME PATTERNS`: one Minari dataset per (env, δt) table.
pub fn export(args: ExportArgs) -> anyhow::Result<()> {
    let mut call = vec!["export", args.minari.as_str()];
    call.extend(args.patterns.iter().map(String::as_str));
    let out = minari_io(&call, args.minari_dir.as_deref())?
        .stderr(Stdio::inherit())
        .output()
        .context("running python -m stride_actor.minari_io export")?;
    ensure!(out.status.success(), "the Minari export failed ({}): see the lines above", out.status);
    let ids = String::from_utf8_lossy(&out.stdout);
    emit(&format!("Minari datasets (minari.load_dataset(...)):\n{ids}"))
}

/// Reads `[u32 little-endian length][stride.v1.Chunk]` frames.
fn frames(bytes: &[u8]) -> anyhow::Result<Vec<Chunk>> {
    let mut chunks = Vec::new();
    let mut rest = bytes;
    while !rest.is_empty() {
        ensure!(rest.len() >= 4, "a frame cut short");
        let (len, tail) = rest.split_at(4);
        let len = u32::from_le_bytes(len.try_into().expect("4 bytes")) as usize;
        ensure!(tail.len() >= len, "a frame cut short");
        let (data, tail) = tail.split_at(len);
        chunks.push(Chunk::decode(data).context("a chunk that does not decode")?);
        rest = tail;
    }
    Ok(chunks)
}

/// `stride import --minari NAME --out DIR`: a Minari dataset as a stride recording.
pub fn import(args: ImportArgs) -> anyhow::Result<()> {
    let name = args.minari.as_str();
    ensure!(
        !args.out.exists() || std::fs::read_dir(&args.out).is_ok_and(|mut d| d.next().is_none()),
        "--out {}: exists and is not empty; an import writes a directory of its own",
        args.out.display()
    );
    let dt = args.dt.map(|d| d.to_string());
    let actor = args.actor_id.to_string();
    let mut call = vec!["import", name, "--actor-id", actor.as_str()];
    if let Some(dt) = &dt {
        call.extend(["--dt", dt.as_str()]);
    }
    if let Some(env) = &args.env_id {
        call.extend(["--env-id", env.as_str()]);
    }
    let mut child = minari_io(&call, args.minari_dir.as_deref())?
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("running python -m stride_actor.minari_io import")?;
    let mut bytes = Vec::new();
    child.stdout.take().context("the import's stdout")?.read_to_end(&mut bytes)?;
    let status = child.wait()?;
    if !status.success() {
        bail!("minari dataset {name}: refused ({status}), nothing imported: see the error above");
    }
    let chunks = frames(&bytes).with_context(|| format!("minari dataset {name}: the chunks from Python"))?;
    // The replay's own rules, on every chunk, before anything is written.
    let mut store = ReplayStore::new(u64::MAX, stride_replay::ingest_limits::IngestLimits::default());
    for chunk in &chunks {
        let view = ChunkView::from_proto(chunk).map_err(|e| {
            anyhow::anyhow!("minari dataset {name}: episode {}: {e}; nothing imported", chunk.episode_id)
        })?;
        if let IngestOutcome::Rejected(r) = store.ingest(&stride_replay::Origin::Live, &view) {
            bail!(
                "minari dataset {name}: episode {} (steps from {}): refused, {r}; nothing imported",
                chunk.episode_id,
                chunk.first_step
            );
        }
    }
    let partial = args.out.with_extension("partial");
    let _ = std::fs::remove_dir_all(&partial);
    let config = RecordConfig { dir: partial.clone(), ..RecordConfig::default() };
    let run_id = format!("minari-{}", name.replace('/', "-"));
    let recorder = Recorder::start(&config, &run_id)?;
    let count = chunks.len();
    for chunk in chunks {
        recorder.record(chunk)?;
    }
    let stats = recorder.finish()?;
    if args.out.exists() {
        std::fs::remove_dir(&args.out).with_context(|| format!("replacing the empty {}", args.out.display()))?;
    }
    std::fs::rename(&partial, &args.out)
        .with_context(|| format!("moving {} to {}", partial.display(), args.out.display()))?;
    info!(dataset = name, chunks = count, segments = stats.segments.len(), out = %args.out.display(), "imported");
    let tables: Vec<String> =
        store.tables().iter().map(|t| format!("{} ({} transitions)", t.key().topic(), t.transitions())).collect();
    emit(&format!(
        "imported {name}: {count} chunk(s) into {}: {}\nserve it: stride replay --no-shm --load '{}/*.mcap'\n",
        args.out.display(),
        tables.join(", "),
        args.out.display()
    ))
}
