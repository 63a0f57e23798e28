//! The crate graph stays layered: a reader of results (`stride-analysis`)
//! builds with the file records alone, without the wire or service stack
//! (shared memory, gRPC, TLS, HTTP). Checked on the lock file by `cargo tree`.

use std::process::Command;

#[test]
fn the_analysis_builds_without_shared_memory_grpc_tls_or_http() -> anyhow::Result<()> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["tree", "--locked", "--offline", "-p", "stride-analysis", "-e", "normal", "--prefix", "none"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()?;
    anyhow::ensure!(out.status.success(), "cargo tree: {}", String::from_utf8_lossy(&out.stderr));
    let tree = String::from_utf8(out.stdout)?;
    let crates: Vec<&str> = tree.lines().filter_map(|l| l.split_whitespace().next()).collect();
    anyhow::ensure!(crates.contains(&"stride-records"), "{tree}");
    for heavy in ["iceoryx2", "rustls", "axum", "tonic", "prost", "stride-proto", "stride-service"] {
        anyhow::ensure!(!crates.contains(&heavy), "stride-analysis depends on {heavy}:\n{tree}");
    }
    Ok(())
}
