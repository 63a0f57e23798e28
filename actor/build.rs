//! Stamps the git commit this crate is built from into `STRIDE_COMMIT`, for
//! the provenance every episode record carries (`src/provenance.rs`).
//! Outside a git checkout (a source tarball) the commit is `unknown`.

use std::path::Path;
use std::process::Command;

/// `git <args>`'s trimmed output, if git ran and succeeded.
fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok().filter(|out| out.status.success())?;
    let text = String::from_utf8(out.stdout).ok()?.trim().to_owned();
    (!text.is_empty()).then_some(text)
}

fn main() {
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".to_owned());
    println!("cargo:rustc-env=STRIDE_COMMIT={commit}");
    // A new commit moves HEAD's branch ref (or HEAD itself when detached).
    if let Some(git_dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let git_dir = Path::new(&git_dir);
        let mut watched = vec![git_dir.join("HEAD"), git_dir.join("packed-refs")];
        if let Ok(head) = std::fs::read_to_string(git_dir.join("HEAD"))
            && let Some(reference) = head.trim().strip_prefix("ref: ")
        {
            watched.push(git_dir.join(reference));
        }
        // Only files that exist: cargo reruns a script every build for a missing one.
        for path in watched.iter().filter(|p| p.exists()) {
            println!("cargo:rerun-if-changed={}", path.display());
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}
