//! docs/CONFIG.md is what the config types say: generated from them
//! (`stride config-reference`), so a key added, renamed, re-typed, given
//! another default or another doc fails here until the page is regenerated.

#[test]
fn the_config_reference_matches_the_config_types() -> anyhow::Result<()> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/CONFIG.md");
    let committed = std::fs::read_to_string(&path)?;
    let generated = stride_deploy::config_reference::config_reference();
    if committed != generated {
        let first = committed.lines().zip(generated.lines()).position(|(a, b)| a != b);
        let line = first.unwrap_or_else(|| committed.lines().count().min(generated.lines().count()));
        anyhow::bail!(
            "docs/CONFIG.md is stale (first difference at line {}: {:?} vs {:?}); regenerate it with \
             `cargo run -p stride-deploy -- config-reference > docs/CONFIG.md`",
            line + 1,
            committed.lines().nth(line),
            generated.lines().nth(line)
        );
    }
    Ok(())
}
