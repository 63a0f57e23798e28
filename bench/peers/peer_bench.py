"""The parts of the peer CQL timing harnesses (``corl_cql.py``, ``jaxcql_cql.py``) that need
neither torch nor jax: the command line, the shapes, the batch, the timing loop, CPU
accounting and the report lines. They follow ``d3rlpy_cql.py`` (its options, its random batch,
its warm-up and window loop, its per-window and summary lines and its JSON record) so the three
peers print comparable rows; that script keeps its own copy and is not changed.

numpy is the only import beyond the standard library, so the tests import this module in the
d3rlpy venv (``bench/peers/.venv``) without CORL's or JaxCQL's packages.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import itertools
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

# `stride bench learner`: OwnedBatch::uniform(256, obs, act, 0) with CqlConfig::paper.
BATCH = 256
N_ACTION_SAMPLES = 10
DISCOUNT = 0.99
DEFAULT_SIZES = "256,64"
# d3rlpy_cql.py times obs 4 / act 1 only, so that is the default; `stride bench learner`
# also times door-open (39x4) and FrankaKitchen (59x9) at the same hidden sizes.
DEFAULT_SHAPES = "4x1"
SHAPE_NAMES = {(4, 1): "pendulum", (39, 4): "door-open", (59, 9): "kitchen"}
# Threads busier than this share of the process's CPU time in the windows count as busy.
BUSY_SHARE = 0.10


@dataclass(frozen=True)
class Shape:
    obs: int
    act: int

    @property
    def label(self) -> str:
        return f"obs {self.obs}, act {self.act}"


class SourceDirError(Exception):
    """The peer's source tree was not given or is not where it was said to be."""


def parse_shapes(text: str) -> list[Shape]:
    """``"4x1,39x4"`` -> [Shape(4, 1), Shape(39, 4)]: observation x action dims."""
    shapes = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        parts = item.lower().split("x")
        if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
            raise argparse.ArgumentTypeError(f"shape {item!r} is not OBSxACT with positive integers (e.g. 39x4)")
        shapes.append(Shape(int(parts[0]), int(parts[1])))
    if not shapes:
        raise argparse.ArgumentTypeError("no shapes given")
    return shapes


def parse_sizes(text: str) -> list[tuple[int, ...]]:
    """``"256,64"`` -> [(256, 256), (64, 64)] (h alone means two hidden layers h-h, as
    d3rlpy_cql.py's ``--sizes``); ``"256-256-256"`` -> [(256, 256, 256)] (the layers spelled out)."""
    sizes: list[tuple[int, ...]] = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        parts = item.split("-")
        if not all(p.isdigit() and int(p) > 0 for p in parts):
            raise argparse.ArgumentTypeError(f"size {item!r} is not H or H-H-... with positive integers")
        widths = tuple(int(p) for p in parts)
        sizes.append(widths * 2 if len(widths) == 1 else widths)
    if not sizes:
        raise argparse.ArgumentTypeError("no sizes given")
    return sizes


def hidden_label(hidden: Sequence[int]) -> str:
    return "-".join(str(h) for h in hidden)


def build_parser(
    description: str, *, threads_help: str, source_option: str, source_env: str, source_help: str
) -> argparse.ArgumentParser:
    """d3rlpy_cql.py's options (same names, defaults and meaning), plus ``--shapes`` and the
    peer's source directory (``source_option``, default from the environment variable
    ``source_env``)."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--threads", type=int, default=2, help=threads_help)
    p.add_argument("--seconds", type=float, default=5.0, help="length of one timing window (default 5)")
    p.add_argument("--windows", type=int, default=3, help="timing windows per size (default 3)")
    p.add_argument(
        "--warmup",
        type=int,
        default=10,
        help="untimed updates before the windows (default 10, as stride bench learner)",
    )
    p.add_argument(
        "--sizes",
        type=parse_sizes,
        default=parse_sizes(DEFAULT_SIZES),
        help="comma-separated hidden widths, h for h-h or h-h-h spelled out (default 256,64)",
    )
    p.add_argument(
        "--shapes",
        type=parse_shapes,
        default=parse_shapes(DEFAULT_SHAPES),
        help="comma-separated OBSxACT dims (default 4x1, as d3rlpy_cql.py; 39x4 is door-open, 59x9 FrankaKitchen)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(source_option, default=None, metavar="DIR", help=f"{source_help} (default: ${source_env})")
    return p


def parse_args(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> argparse.Namespace:
    args = parser.parse_args(argv)
    if args.threads < 1:
        parser.error("--threads must be at least 1")
    if args.windows < 1:
        parser.error("--windows must be at least 1")
    if args.warmup < 0:
        parser.error("--warmup must not be negative")
    if not args.seconds > 0:
        parser.error("--seconds must be positive")
    return args


def resolve_source_dir(
    value: str | None,
    *,
    option: str,
    env_var: str,
    required: Sequence[str],
    what: str,
    environ: Mapping[str, str] | None = None,
) -> Path:
    """The source tree from ``option``'s value, else ``$env_var``; it must hold every path in
    ``required``. Raises SourceDirError with a message that names the option and the variable."""
    env = os.environ if environ is None else environ
    given = value if value else env.get(env_var)
    if not given:
        raise SourceDirError(
            f"no {what} source tree: give {option} DIR or set {env_var}=DIR "
            f"(DIR holds {required[0]}; bench/peers/README.md says how to get it)"
        )
    where = f"{option} {given}" if value else f"{env_var}={given}"
    root = Path(given).expanduser()
    if not root.is_dir():
        raise SourceDirError(f"{where}: not a directory (it should be a checkout of {what})")
    missing = [r for r in required if not (root / r).is_file()]
    if missing:
        raise SourceDirError(f"{where}: {', '.join(missing)} not found there (is it a checkout of {what}?)")
    return root.resolve()


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def source_info(root: Path, pinned_sha256: Mapping[str, str], pinned_commit: str) -> dict[str, Any]:
    """What the harness ran: the checkout's commit (when it is a git work tree) and whether each
    file the timed step runs is byte for byte the one of the pinned commit."""
    files = {name: file_sha256(root / name) for name in pinned_sha256}
    commit = None
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--show-toplevel", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
        lines = out.stdout.split()
        # Only the tree's own repository: not one that merely contains the directory.
        if out.returncode == 0 and len(lines) == 2 and Path(lines[0]).resolve() == root.resolve():
            commit = lines[1]
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "dir": str(root),
        "git_head": commit,
        "pinned_commit": pinned_commit,
        "files_sha256": files,
        "files_match_pinned": all(files[n] == pinned_sha256[n] for n in files),
    }


def uniform_batch(seed: int, obs: int, act: int) -> dict[str, np.ndarray]:
    """d3rlpy_cql.py's ``make_batch`` arrays, drawn in its order (next actions too, which no
    CQL uses, so that the same seed gives the same numbers): uniform in (-0.9, 0.9), terminals 0.
    Rewards and terminals are (BATCH, 1)."""
    rng = np.random.default_rng(seed)

    def u(*shape: int) -> np.ndarray:
        return rng.uniform(-0.9, 0.9, size=shape).astype(np.float32)

    return {
        "observations": u(BATCH, obs),
        "actions": u(BATCH, act),
        "rewards": u(BATCH, 1),
        "next_observations": u(BATCH, obs),
        "next_actions": u(BATCH, act),
        "terminals": np.zeros((BATCH, 1), dtype=np.float32),
    }


def mlp_params(n_in: int, hidden: Sequence[int], n_out: int) -> int:
    """Weights and biases of Linear layers n_in -> hidden... -> n_out."""
    dims = [n_in, *hidden, n_out]
    return sum(a * b + b for a, b in itertools.pairwise(dims))


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) from the first line of /proc/stat, or None."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
        return fields[7], sum(fields[:8])
    except (OSError, IndexError, ValueError):
        return None


def steal_between(start: tuple[int, int] | None, end: tuple[int, int] | None) -> float | None:
    """Percent of all CPU ticks between two /proc/stat readings that were stolen."""
    if start is None or end is None or end[1] <= start[1]:
        return None
    return 100.0 * (end[0] - start[0]) / (end[1] - start[1])


def parse_task_stat(text: str, clock_ticks: int) -> tuple[str, float]:
    """(thread name, user + system CPU seconds) from a /proc/<pid>/task/<tid>/stat line."""
    name = text[text.index("(") + 1 : text.rindex(")")]
    fields = text[text.rindex(")") + 2 :].split()
    # fields[0] is field 3 (state); utime and stime are fields 14 and 15.
    return name, (int(fields[11]) + int(fields[12])) / clock_ticks


def thread_cpu_times() -> dict[int, tuple[str, float]]:
    """{thread id: (name, CPU seconds)} for this process's threads (empty where /proc is not)."""
    out: dict[int, tuple[str, float]] = {}
    try:
        ticks = os.sysconf("SC_CLK_TCK")
        tids = os.listdir("/proc/self/task")
    except (OSError, ValueError):
        return out
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                out[int(tid)] = parse_task_stat(f.read(), ticks)
        except (OSError, ValueError):
            continue
    return out


def thread_usage(
    before: Mapping[int, tuple[str, float]], after: Mapping[int, tuple[str, float]], main_tid: int | None
) -> list[dict[str, Any]]:
    """The threads that used CPU between the two snapshots, busiest first, each with its share
    of the process's CPU time in that span (``main`` marks the thread that runs the update loop)."""
    used = []
    for tid, (name, seconds) in after.items():
        delta = seconds - (before[tid][1] if tid in before else 0.0)
        if delta > 0:
            used.append((delta, tid, name))
    total = sum(d for d, _, _ in used)
    used.sort(key=lambda x: (-x[0], x[1]))
    return [
        {
            "name": name,
            "main": tid == main_tid,
            "cpu_seconds": round(delta, 3),
            "share": round(delta / total, 3) if total > 0 else 0.0,
        }
        for delta, tid, name in used
    ]


def busy_threads(usage: Sequence[Mapping[str, Any]]) -> int:
    return sum(1 for t in usage if t["share"] >= BUSY_SHARE)


def time_windows(
    step: Callable[[], Any],
    *,
    seconds: float,
    windows: int,
    warmup: int,
    clock: Callable[[], float] = time.perf_counter,
    cpu_clock: Callable[[], float] = time.process_time,
    ticks: Callable[[], tuple[int, int] | None] = cpu_ticks,
    threads: Callable[[], Mapping[int, tuple[str, float]]] = thread_cpu_times,
    main_tid: int | None = None,
    after_warmup: Callable[[], None] | None = None,
) -> tuple[dict[str, Any], Any]:
    """d3rlpy_cql.py's loop: ``warmup`` untimed calls of ``step``, then ``windows`` windows that
    each run whole steps until ``seconds`` of wall clock have passed (``after_warmup`` is called
    between the two). Returns the timing record and the last step's return value. Also records
    the process CPU seconds of each window and, over all windows, the steal (/proc/stat) and the
    CPU time per thread (/proc/self/task)."""
    last = None
    t0 = clock()
    for _ in range(warmup):
        last = step()
    warmup_s = clock() - t0
    if after_warmup is not None:
        after_warmup()

    start_ticks = ticks()
    before = threads()
    results = []
    for _ in range(windows):
        n = 0
        c0 = cpu_clock()
        start = clock()
        while True:
            last = step()
            n += 1
            elapsed = clock() - start
            if elapsed >= seconds:
                break
        cpu = cpu_clock() - c0
        results.append(
            {
                "updates": n,
                "seconds": elapsed,
                "updates_per_s": n / elapsed,
                "cpu_seconds": cpu,
                "cpu_per_wall": cpu / elapsed,
            }
        )
    end_ticks = ticks()
    usage = thread_usage(before, threads(), main_tid)

    rates = [w["updates_per_s"] for w in results]
    # the window whose rate is the median (the upper one for an even count), as d3rlpy_cql.py
    med_w = sorted(results, key=lambda w: w["updates_per_s"])[len(results) // 2]
    record = {
        "warmup_updates": warmup,
        "warmup_seconds": warmup_s,
        "windows": results,
        "updates_per_s_median": statistics.median(rates),
        "updates_per_s_best": max(rates),
        "median_window": med_w,
        "steal_percent": steal_between(start_ticks, end_ticks),
        "thread_usage": usage[:8],
        "busy_threads": busy_threads(usage),
    }
    return record, last


def finite_metrics(metrics: Mapping[str, Any]) -> tuple[dict[str, float], bool]:
    values = {k: float(v) for k, v in metrics.items()}
    return values, all(np.isfinite(v) for v in values.values())


def json_safe(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` with non-finite floats as strings ("inf", "-inf", "nan"): strict JSON has no
    Infinity (CORL's and JaxCQL's `cql_clip_diff_min/max` default to -inf / inf)."""
    return {k: str(v) if isinstance(v, float) and not np.isfinite(v) else v for k, v in values.items()}


def window_line(hidden: Sequence[int], index: int, window: Mapping[str, Any]) -> str:
    """d3rlpy_cql.py's per-window line."""
    h = hidden_label(hidden)
    return (
        f"  {h} window {index + 1}: {window['updates_per_s']:.1f} updates/s "
        f"({window['updates']} updates in {window['seconds']:.2f} s)"
    )


def summary_line(label: str, hidden: Sequence[int], shape: Shape, threads: int, result: Mapping[str, Any]) -> str:
    """d3rlpy_cql.py's summary line, ``{label} CQL {h}-{h} threads {n}: ...``; a shape other
    than obs 4 / act 1 (d3rlpy_cql.py's only one) is named after the sizes."""
    m = result["median_window"]
    steal = "n/a" if result["steal_percent"] is None else f"{result['steal_percent']:.1f} %"
    shape_text = "" if (shape.obs, shape.act) == (4, 1) else f" obs {shape.obs} act {shape.act}"
    return (
        f"{label} CQL {hidden_label(hidden)}{shape_text} threads {threads}: "
        f"{result['updates_per_s_median']:.1f} updates/s ({m['updates']} updates in {m['seconds']:.2f} "
        f"seconds; median of {len(result['windows'])} windows, best {result['updates_per_s_best']:.1f}; "
        f"steal {steal})"
    )


def threads_line(hidden: Sequence[int], result: Mapping[str, Any]) -> str:
    """Which threads did the work in the windows, from the process's per-thread CPU time."""
    usage = result["thread_usage"]
    if not usage:
        return f"  {hidden_label(hidden)} threads: n/a (no /proc/self/task)"
    top = ", ".join(f"{t['name']}{' (main)' if t['main'] else ''} {100 * t['share']:.0f} %" for t in usage[:4])
    cpu = sum(w["cpu_seconds"] for w in result["windows"]) / sum(w["seconds"] for w in result["windows"])
    return (
        f"  {hidden_label(hidden)} CPU: {cpu:.2f} CPU-seconds per second; {result['busy_threads']} thread(s) "
        f"with >= {100 * BUSY_SHARE:.0f} % of it: {top}"
    )


def header_line(shapes: Sequence[Shape], warmup: int, windows: int, seconds: float) -> str:
    """d3rlpy_cql.py's ``CQL update, obs 4, act 1, batch 256, ...`` line, for several shapes."""
    shape_text = " and ".join(s.label for s in shapes)
    return (
        f"CQL update, {shape_text}, batch {BATCH}, {N_ACTION_SAMPLES} CQL actions; {warmup} warm-up updates, "
        f"then {windows} window(s) of {seconds:g} s"
    )


def load_warning(load1: float, runtime: str) -> str | None:
    """d3rlpy_cql.py's warning when the 1-minute load average is above 0.5 before the run."""
    if load1 <= 0.5:
        return None
    return (
        f"WARNING: 1-minute load average {load1:.2f} before the run: other processes are using the CPUs. "
        f"{runtime} slows down by up to tens of times when its threads are descheduled; treat these "
        "numbers as a smoke test."
    )


def package_version(name: str) -> str | None:
    """The installed version of distribution `name`, or None where it is not installed."""
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def print_result(label: str, shape: Shape, hidden: Sequence[int], threads: int, result: Mapping[str, Any]) -> None:
    """One measured size as every harness reports it: its windows, the threads line and the
    summary line on stdout, a warning on stderr where a loss was not finite."""
    for i, w in enumerate(result["windows"]):
        print(window_line(hidden, i, w), flush=True)
    print(threads_line(hidden, result), flush=True)
    print(summary_line(label, hidden, shape, threads, result), flush=True)
    if not result["finite"]:
        print(f"WARNING: non-finite losses at {hidden_label(hidden)}: {result['last_metrics']}", file=sys.stderr)


def print_header(args: argparse.Namespace, load1: float, runtime: str) -> None:
    """The run's header line and, where other processes load the CPUs, the warning naming
    the runtime whose threads suffer from it."""
    print(header_line(args.shapes, args.warmup, args.windows, args.seconds), flush=True)
    warning = load_warning(load1, runtime)
    if warning:
        print(warning, flush=True)
