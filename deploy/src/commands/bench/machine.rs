//! What a benchmark report says about the machine it ran on: CPU count and
//! model, the profile that built the binary, and the CPU steal during a
//! measurement (the development machines are shared VMs).

/// Steal ticks and total ticks from `/proc/stat`.
#[derive(Debug, Clone, Copy)]
pub struct CpuTicks {
    steal: u64,
    total: u64,
}

impl CpuTicks {
    /// The counters now (None where `/proc/stat` cannot be read).
    pub fn now() -> Option<Self> {
        let stat = std::fs::read_to_string("/proc/stat").ok()?;
        let fields: Vec<u64> = stat.lines().next()?.split_whitespace().skip(1).filter_map(|f| f.parse().ok()).collect();
        Some(Self { steal: *fields.get(7)?, total: fields.iter().take(8).sum() })
    }
}

/// The steal share since `start`, as the report prints it.
pub fn steal_since(start: Option<CpuTicks>) -> String {
    match (start, CpuTicks::now()) {
        (Some(a), Some(b)) if b.total > a.total => {
            format!("{:.1} %", 100.0 * (b.steal - a.steal) as f64 / (b.total - a.total) as f64)
        }
        _ => "n/a".into(),
    }
}

/// The CPU model from `/proc/cpuinfo`.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// Logical CPUs available to this process.
pub fn cpus() -> usize {
    std::thread::available_parallelism().map_or(0, |n| n.get())
}

/// The cargo profile that built this binary: the README's `cargo run` is the
/// dev profile (dependencies optimised, this workspace's debug assertions on).
pub fn profile() -> &'static str {
    if cfg!(debug_assertions) { "dev profile" } else { "release profile" }
}

/// An iceoryx2 service prefix no other benchmark or test uses.
pub fn unique_prefix(kind: &str) -> String {
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
    format!("stride/bench-{kind}-{}-{nanos}", std::process::id())
}
