"""The pure parts of the CORL and JaxCQL timing harnesses (``peer_bench.py``, ``corl_cql.py``,
``jaxcql_cql.py``): options, shapes, batch, timing loop, report lines, source-tree errors.
They run in the d3rlpy venv: no jax, no CORL source, no pyrallis or wandb."""

from __future__ import annotations

import argparse
import ast
import itertools
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import corl_cql
import jaxcql_cql
import peer_bench
from peer_bench import Shape

HERE = Path(__file__).resolve().parent.parent


def d3rlpy_defaults() -> dict[str, Any]:
    """``default=`` of every ``p.add_argument("--x", ...)`` in d3rlpy_cql.py, read from its source."""
    tree = ast.parse((HERE / "d3rlpy_cql.py").read_text())
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "add_argument":
            flag = node.args[0]
            assert isinstance(flag, ast.Constant)
            for kw in node.keywords:
                if kw.arg == "default":
                    out[str(flag.value)] = ast.literal_eval(kw.value)
    return out


@pytest.mark.parametrize("module", [corl_cql, jaxcql_cql])
def test_options_and_defaults_are_d3rlpy_cqls(module: Any) -> None:
    want = d3rlpy_defaults()
    assert set(want) == {"--threads", "--seconds", "--windows", "--warmup", "--sizes", "--seed"}
    args = module.build_parser().parse_args([])
    for flag, value in want.items():
        ours = getattr(args, flag[2:])
        if flag == "--sizes":
            assert ours == peer_bench.parse_sizes(value) == [(256, 256), (64, 64)]
        else:
            assert ours == value, flag
    assert args.shapes == [Shape(4, 1)], "d3rlpy_cql.py times obs 4 / act 1 only"


def test_sizes_are_h_h_or_spelled_out() -> None:
    assert peer_bench.parse_sizes("256,64") == [(256, 256), (64, 64)]
    assert peer_bench.parse_sizes("256-256-256, 32") == [(256, 256, 256), (32, 32)]
    for bad in ("", "0", "64,x", "64--64", "-64"):
        with pytest.raises(argparse.ArgumentTypeError):
            peer_bench.parse_sizes(bad)


def test_shapes_list() -> None:
    assert peer_bench.parse_shapes("4x1,39x4,59x9") == [Shape(4, 1), Shape(39, 4), Shape(59, 9)]
    assert [peer_bench.SHAPE_NAMES[(s.obs, s.act)] for s in peer_bench.parse_shapes("4X1, 39x4")] == [
        "pendulum",
        "door-open",
    ]
    for bad in ("", "4", "4x", "x1", "0x1", "4x1x2", "4x-1"):
        with pytest.raises(argparse.ArgumentTypeError):
            peer_bench.parse_shapes(bad)
    args = corl_cql.build_parser().parse_args(["--shapes", "39x4", "--sizes", "64", "--lagrange"])
    assert (args.shapes, args.sizes, args.lagrange) == ([Shape(39, 4)], [(64, 64)], True)


def test_bad_counts_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--threads", "0"], ["--windows", "0"], ["--warmup", "-1"], ["--seconds", "0"]):
        with pytest.raises(SystemExit) as e:
            peer_bench.parse_args(jaxcql_cql.build_parser(), argv)
        assert e.value.code == 2
        assert argv[0] in capsys.readouterr().err


@pytest.mark.parametrize(
    ("module", "option", "env_var", "marker"),
    [
        (corl_cql, "--corl-dir", "CORL_DIR", "algorithms/offline/cql.py"),
        (jaxcql_cql, "--jaxcql-dir", "JAXCQL_DIR", "JaxCQL/conservative_sac.py"),
    ],
)
def test_a_missing_source_tree_is_a_clear_error_naming_the_option(
    module: Any,
    option: str,
    env_var: str,
    marker: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.delenv(env_var, raising=False)
    fast = ["--seconds", "0.01", "--windows", "1", "--warmup", "0", "--sizes", "8"]

    def error(argv: list[str]) -> str:
        # Exits in argument handling, before torch, jax or the peer's code is imported.
        with pytest.raises(SystemExit) as e:
            module.main(argv + fast)
        assert e.value.code == 2
        return capsys.readouterr().err

    err = error([])
    assert option in err
    assert env_var in err
    assert marker in err
    err = error([option, str(tmp_path / "nowhere")])
    assert f"{option} {tmp_path / 'nowhere'}: not a directory" in err
    monkeypatch.setenv(env_var, str(tmp_path))
    err = error([])
    assert f"{env_var}={tmp_path}" in err
    assert marker in err
    assert "not found" in err


def test_source_dir_from_option_or_environment(tmp_path: Path) -> None:
    (tmp_path / "a" / "pkg").mkdir(parents=True)
    (tmp_path / "a" / "pkg" / "m.py").write_text("x = 1\n")
    (tmp_path / "b").mkdir()
    kw: dict[str, Any] = {"option": "--x-dir", "env_var": "X_DIR", "required": ["pkg/m.py"], "what": "x"}
    env = {"X_DIR": str(tmp_path / "a")}
    assert peer_bench.resolve_source_dir(None, environ=env, **kw) == (tmp_path / "a").resolve()
    # The option wins over the variable.
    with pytest.raises(peer_bench.SourceDirError, match=r"--x-dir .*/b: pkg/m.py not found"):
        peer_bench.resolve_source_dir(str(tmp_path / "b"), environ=env, **kw)
    with pytest.raises(peer_bench.SourceDirError, match="give --x-dir DIR or set X_DIR=DIR"):
        peer_bench.resolve_source_dir(None, environ={}, **kw)


def test_source_info_checks_the_pinned_files(tmp_path: Path) -> None:
    (tmp_path / "m.py").write_text("x = 1\n")
    digest = peer_bench.file_sha256(tmp_path / "m.py")
    info = peer_bench.source_info(tmp_path, {"m.py": digest}, "c0ffee")
    assert info["files_match_pinned"] is True
    assert info["git_head"] is None, "tmp_path is no git work tree"
    assert peer_bench.source_info(tmp_path, {"m.py": "0" * 64}, "c0ffee")["files_match_pinned"] is False
    if shutil.which("git") is None:
        return
    git = ["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "m.py"], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "m"], check=True)
    head = subprocess.run([*git, "rev-parse", "HEAD"], check=True, capture_output=True, text=True).stdout.strip()
    assert peer_bench.source_info(tmp_path, {"m.py": digest}, head)["git_head"] == head
    # A directory inside someone else's repository is not that repository's checkout.
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "m.py").write_text("x = 1\n")
    assert peer_bench.source_info(tmp_path / "sub", {"m.py": digest}, head)["git_head"] is None


def test_the_batch_is_d3rlpy_cqls_batch() -> None:
    import d3rlpy_cql

    theirs = d3rlpy_cql.make_batch(7)
    ours = peer_bench.uniform_batch(7, 4, 1)
    for key in ("observations", "actions", "rewards", "next_observations", "terminals"):
        np.testing.assert_array_equal(ours[key], getattr(theirs, key), err_msg=key)
    assert ours["rewards"].shape == ours["terminals"].shape == (peer_bench.BATCH, 1)
    door = peer_bench.uniform_batch(0, 39, 4)
    assert door["observations"].shape == (256, 39)
    assert door["actions"].shape == (256, 4)
    assert door["observations"].dtype == np.float32
    assert np.abs(door["observations"]).max() < 0.9
    jb = jaxcql_cql.jax_batch(door)
    assert jb["rewards"].shape == jb["dones"].shape == (256,)
    np.testing.assert_array_equal(jb["actions"], door["actions"])


def test_parameter_counts() -> None:
    # 4 -> 64 -> 64 -> 2: what both harnesses check their policies against (plus 2 Scalars).
    assert peer_bench.mlp_params(4, (64, 64), 2) == 4 * 64 + 64 + 64 * 64 + 64 + 64 * 2 + 2 == 4610
    assert peer_bench.mlp_params(5, (256, 256, 256), 1) == 5 * 256 + 256 + 2 * (256 * 256 + 256) + 257


class FakeClock:
    """Each step takes `dt` seconds of wall clock and `cpu` of process CPU."""

    def __init__(self, dt: float, cpu: float):
        self.t = 100.0
        self.c = 5.0
        self.dt, self.cpu = dt, cpu
        self.calls = 0

    def step(self) -> dict[str, float]:
        self.calls += 1
        self.t += self.dt
        self.c += self.cpu
        return {"loss": float(self.calls)}


def test_timing_windows_are_d3rlpy_cqls_loop() -> None:
    fake = FakeClock(dt=0.25, cpu=0.2)
    seen = []
    ticks = iter([(10, 1000), (15, 1100)])
    snaps = iter([{1: ("python", 1.0), 2: ("tf_XLAEigen", 0.0)}, {1: ("python", 1.5), 2: ("tf_XLAEigen", 3.0)}])
    record, last = peer_bench.time_windows(
        fake.step,
        seconds=1.0,
        windows=3,
        warmup=2,
        clock=lambda: fake.t,
        cpu_clock=lambda: fake.c,
        ticks=lambda: next(ticks),
        threads=lambda: next(snaps),
        main_tid=1,
        after_warmup=lambda: seen.append(fake.calls),
    )
    assert seen == [2], "after_warmup runs once, after the warm-up updates"
    assert last == {"loss": 14.0}, "2 warm-up + 3 windows of 4 updates"
    assert record["warmup_updates"] == 2
    assert record["warmup_seconds"] == pytest.approx(0.5)
    assert [w["updates"] for w in record["windows"]] == [4, 4, 4]
    assert record["updates_per_s_median"] == pytest.approx(4.0) == record["updates_per_s_best"]
    assert record["windows"][0]["cpu_per_wall"] == pytest.approx(0.8)
    assert record["steal_percent"] == pytest.approx(5.0)
    assert record["busy_threads"] == 2
    assert record["thread_usage"][0] == {"name": "tf_XLAEigen", "main": False, "cpu_seconds": 3.0, "share": 0.857}
    assert record["thread_usage"][1]["main"] is True


def test_the_median_window_is_the_upper_middle_one() -> None:
    # Windows of 2, 8 and 4 updates per second (binary fractions: the sums are exact).
    durations = itertools.chain([0.5] * 2, [0.125] * 8, [0.25] * 4)

    t = [0.0]

    def step() -> None:
        t[0] += next(durations)

    record, _ = peer_bench.time_windows(
        step, seconds=1.0, windows=3, warmup=0, clock=lambda: t[0], ticks=lambda: None, threads=dict
    )
    assert [w["updates_per_s"] for w in record["windows"]] == [2.0, 8.0, 4.0]
    assert record["median_window"]["updates"] == 4
    assert record["updates_per_s_median"] == 4.0
    assert record["updates_per_s_best"] == 8.0
    assert record["steal_percent"] is None
    assert record["thread_usage"] == []
    assert record["busy_threads"] == 0


def test_task_stat_parsing() -> None:
    # A thread name may hold spaces and parentheses; utime and stime are fields 14 and 15.
    line = "4242 (tf (XLA) Eigen) S 1 2 3 4 5 6 7 8 9 10 250 50 0 0 20 0 30 0\n"
    assert peer_bench.parse_task_stat(line, 100) == ("tf (XLA) Eigen", 3.0)
    here = peer_bench.thread_cpu_times()
    if Path("/proc/self/task").is_dir():
        assert here
        assert all(isinstance(name, str) and s >= 0 for name, s in here.values())


def result(median: float, best: float, updates: int, seconds: float, steal: float | None) -> dict[str, Any]:
    w = {"updates": updates, "seconds": seconds, "updates_per_s": updates / seconds}
    return {
        "windows": [w, w, w],
        "median_window": w,
        "updates_per_s_median": median,
        "updates_per_s_best": best,
        "steal_percent": steal,
    }


def test_summary_and_window_lines_are_d3rlpy_cqls() -> None:
    # The example line of bench/peers/README.md, printed by d3rlpy_cql.py.
    r = result(6.4, 7.2, 20, 3.11, 0.2)
    line = peer_bench.summary_line("d3rlpy 2.8.1 torch 2.6.0+cu124", (256, 256), Shape(4, 1), 1, r)
    assert line == (
        "d3rlpy 2.8.1 torch 2.6.0+cu124 CQL 256-256 threads 1: 6.4 updates/s (20 updates in 3.11 seconds; "
        "median of 3 windows, best 7.2; steal 0.2 %)"
    )
    door = peer_bench.summary_line(
        "JaxCQL bac4299 jax 0.10.2", (64, 64), Shape(39, 4), 2, result(80.0, 81.25, 400, 5.0, None)
    )
    assert door == (
        "JaxCQL bac4299 jax 0.10.2 CQL 64-64 obs 39 act 4 threads 2: 80.0 updates/s (400 updates in 5.00 seconds; "
        "median of 3 windows, best 81.2; steal n/a)"
    )
    w = {"updates": 31, "seconds": 5.04, "updates_per_s": 31 / 5.04}
    assert peer_bench.window_line((256, 256), 1, w) == "  256-256 window 2: 6.2 updates/s (31 updates in 5.04 s)"
    assert peer_bench.header_line([Shape(4, 1), Shape(39, 4)], 10, 3, 5.0) == (
        "CQL update, obs 4, act 1 and obs 39, act 4, batch 256, 10 CQL actions; 10 warm-up updates, "
        "then 3 window(s) of 5 s"
    )


def test_a_result_prints_its_windows_threads_and_summary_and_warns_on_non_finite_losses(
    capsys: pytest.CaptureFixture[str],
) -> None:
    r = dict(result(6.4, 7.2, 20, 3.11, 0.2))
    r["windows"] = [{"updates": 20, "seconds": 3.11, "updates_per_s": 20 / 3.11}]
    r["thread_usage"] = []
    r["finite"], r["last_metrics"] = True, {}
    peer_bench.print_result("CORL eeeeef2 torch 2.6.0", Shape(4, 1), (64, 64), 1, r)
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert lines[0] == "  64-64 window 1: 6.4 updates/s (20 updates in 3.11 s)"
    assert lines[-1].startswith("CORL eeeeef2 torch 2.6.0 CQL 64-64 threads 1: 6.4 updates/s")
    assert err == ""
    r["finite"], r["last_metrics"] = False, {"qf_loss": float("nan")}
    peer_bench.print_result("CORL eeeeef2 torch 2.6.0", Shape(4, 1), (64, 64), 1, r)
    assert "WARNING: non-finite losses at 64-64" in capsys.readouterr().err
    assert peer_bench.package_version("numpy") == np.__version__
    assert peer_bench.package_version("no-such-distribution-stride") is None


def test_threads_line_names_the_busy_threads() -> None:
    r = {
        "windows": [{"cpu_seconds": 0.9, "seconds": 1.0}, {"cpu_seconds": 1.1, "seconds": 1.0}],
        "busy_threads": 2,
        "thread_usage": [
            {"name": "tf_XLAEigen", "main": False, "cpu_seconds": 1.6, "share": 0.8},
            {"name": "python", "main": True, "cpu_seconds": 0.34, "share": 0.17},
            {"name": "python", "main": False, "cpu_seconds": 0.06, "share": 0.03},
        ],
    }
    assert peer_bench.threads_line((64, 64), r) == (
        "  64-64 CPU: 1.00 CPU-seconds per second; 2 thread(s) with >= 10 % of it: "
        "tf_XLAEigen 80 %, python (main) 17 %, python 3 %"
    )


def test_load_warning_and_json_safe() -> None:
    assert peer_bench.load_warning(0.5, "x") is None
    assert "load average 2.00" in (peer_bench.load_warning(2.0, "XLA's CPU thread pool") or "")
    assert peer_bench.json_safe({"a": float("-inf"), "b": 1.5, "c": "s", "d": float("nan")}) == {
        "a": "-inf",
        "b": 1.5,
        "c": "s",
        "d": "nan",
    }


def test_jax_thread_environment() -> None:
    one = jaxcql_cql.thread_environment(1, {"XLA_FLAGS": "--xla_dump_to=/tmp/x --xla_cpu_multi_thread_eigen=true"})
    assert one == {
        "PJRT_NPROC": "1",
        "XLA_FLAGS": "--xla_dump_to=/tmp/x --xla_cpu_multi_thread_eigen=false",
        "JAX_PLATFORMS": "cpu",
    }
    two = jaxcql_cql.thread_environment(2, {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false"})
    assert two == {"PJRT_NPROC": "2", "XLA_FLAGS": None, "JAX_PLATFORMS": "cpu"}


def test_peer_settings() -> None:
    c = corl_cql.corl_settings((64, 64), lagrange=False, seed=3)
    assert (c["batch_size"], c["discount"], c["cql_n_actions"], c["cql_lagrange"]) == (256, 0.99, 10, False)
    assert (c["cql_alpha"], c["policy_lr"], c["qf_lr"], c["q_n_hidden_layers"], c["seed"]) == (5.0, 1e-4, 3e-4, 2, 3)
    assert "cql_target_action_gap" not in c
    assert corl_cql.corl_settings((256, 256, 256), lagrange=True, seed=0)["cql_target_action_gap"] == 10.0
    j = jaxcql_cql.jaxcql_settings(4)
    assert (j["cql_n_actions"], j["cql_lagrange"], j["cql_min_q_weight"], j["target_entropy"]) == (10, False, 5.0, -4.0)


def test_corl_record_has_d3rlpy_cqls_fields(monkeypatch: pytest.MonkeyPatch) -> None:
    """corl_cql.measure around a stand-in trainer (CORL's code is not here) against the record
    d3rlpy_cql.measure returns for two real 8-8 updates."""
    import d3rlpy_cql

    theirs = d3rlpy_cql.measure(8, 1, 0.001, 1, 1, 0)

    class Trainer:
        def train(self, batch: list[Any]) -> dict[str, float]:
            assert [tuple(t.shape) for t in batch] == [(256, 4), (256, 1), (256, 1), (256, 4), (256, 1)]
            return {"qf1_loss": 1.0}

    params = {"policy": 1, "critics": 2, "critic_count": 2}
    monkeypatch.setattr(corl_cql, "build_trainer", lambda *a: (Trainer(), {"seed": 0}, {"actor": "x"}, params))
    ours = corl_cql.measure(None, Shape(4, 1), (8, 8), 1, 0.001, 1, 1, 0, False)  # type: ignore[arg-type]
    assert set(theirs) <= set(ours)
    assert (ours["hidden"], ours["finite"], ours["last_metrics"]) == ([8, 8], True, {"qf1_loss": 1.0})


@pytest.mark.parametrize(("module", "heavy"), [("corl_cql", "torch"), ("jaxcql_cql", "jax"), ("peer_bench", "torch")])
def test_the_harnesses_import_nothing_heavy_at_the_top(module: str, heavy: str) -> None:
    code = f"import sys, {module}; print(sorted(m for m in ('torch', 'jax', 'flax', 'd3rlpy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=HERE, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
