"""Seeded fuzzing of the command line, in process: no input ever gives a traceback.

Each case is a random mutation of a scenario file, of ``--set`` values, of a
sweep file or of the command line itself (huge numbers, deep nesting, wrong
encodings, odd paths, work too large), run through ``spa_mj.cli.main`` in its
own working directory. For every case: the exit status is 0, 1 or 2 and never
the last-resort "internal error"; exit 2 is exactly one line on stderr and
writes nothing; no temporary or claim file is left anywhere; MuJoCo writes no
log into the working directory. Cases that are certainly bad (an unknown key,
bytes that are not UTF-8, a malformed sweep table, an unwritable ``--out``)
must give exit 2. Valid runs are kept tiny (t_final = 0.02 s).
"""

from __future__ import annotations

import hashlib
import json
import os
import random
from pathlib import Path

import pytest

from spa_mj import cli

SEED = 20261213
CASES = 400
TINY = ["--set", "sim.t_final=0.02", "--set", "sim.t_steady=0.01"]

DEEP = "[" * 60 + "]" * 60
ODD_TEXT = ["0", "-1", "-0.0", "1e308", "-1e308", "1e-308", "5e-324", "1" + "0" * 30, "9223372036854775807",
            "-9223372036854775808", "1" + "0" * 400, "9" * 5000, "nan", "inf", "-inf", '""', '"x"', '"\u2028"',
            "true", "[]", "[1, 2, 3]", "{}", "{a = 1}", DEEP, "[[1, 2], [3]]", "1979-05-27", '"' + "9" * 100 + '"',
            "1e999999", "[1e308, 1e308, 1e308, 1e308]", "[0.5, 0.0, 0.0, 1e300]", "{kind = \"lqr\", kp = 1.0}",
            "{kind = \"pid\"}", "{kind = \"noise\", dt = 1e-9}", "[", "{", '"unterminated', "= 5", "0x7fffffffffffffff"]
KEYS = ["plant.Jd", "plant.Jl", "plant.c11", "plant.c12", "plant.gr", "plant.k", "plant.backlash",
        "plant.drive_friction", "plant.load_friction", "nominal.k", "nominal.Jd", "reference.amplitude",
        "reference.frequency", "reference.kind", "disturbance.kind", "disturbance.amplitude",
        "disturbance.frequency", "disturbance.on", "disturbance.seed", "disturbance.dt", "disturbance.t_start",
        "controller.kind", "controller.c", "controller.eps", "controller.gamma", "controller.eta", "controller.a",
        "controller.phi0", "controller.kp", "controller.lqr_r", "controller.lqr_q", "controller.rbf.centers",
        "controller.rbf.width", "controller.rbf.input_scale", "sim.engine", "sim.t_final", "sim.x0",
        "sim.record_dt", "sim.t_steady", "sim.timestep", "sim.integrator", "sim.control_mode",
        "sim.control_period", "sim.method", "sim.rtol", "sim.atol", "sim.divergence_bound", "controller",
        "disturbance", "plant", "nominal"]  # not "sim": a whole [sim] table would undo t_final = 0.02
UNKNOWN_KEYS = ["plant.foo", "bogus.x", "controller.rbf.bogus", "sim.t_finale", "nominal.backlash", "reference.phase"]
BAD_KEY_SYNTAX = ["", ".", "a..b", "sim.", ".sim", " = "]
VALID_CONTROLLERS = [{"kind": "spa", "rbf": {"input_scale": "auto"}}, {"kind": "spa"}, {"kind": "lqr"},
                     {"kind": "pid"}, {"kind": "ideal", "eps": 0.1},
                     {"kind": "full_rbf", "rbf": {"input_scale": "auto"}}]
VALID_DISTURBANCES = [{"kind": "none"}, {"kind": "sine"}, {"kind": "step", "t_start": 0.01},
                      {"kind": "noise", "seed": 3}, {"kind": "sine", "on": "load"}]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if not isinstance(v, float) or v == v and abs(v) != float("inf") else (
            "nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(e)}" for k, e in v.items()) + "}"


def _toml(doc: dict, raw: dict | None = None) -> str:
    """A scenario dict as TOML; ``raw`` maps dotted keys to value TEXT written verbatim
    in place of the key's value (a bare section name replaces that whole section)."""
    tables: dict[str, dict[str, str]] = {}
    for sec, body in doc.items():
        for k, v in body.items():
            if isinstance(v, dict):
                tables.setdefault(f"{sec}.{k}", {}).update({kk: _toml_value(vv) for kk, vv in v.items()})
            else:
                tables.setdefault(sec, {})[k] = _toml_value(v)
    top: dict[str, str] = {}
    for dotted, text in (raw or {}).items():
        head, _, key = dotted.rpartition(".")
        if not head:
            for t in [t for t in tables if t == key or t.startswith(key + ".")]:
                del tables[t]
            top[key] = text
        else:
            tables.setdefault(head, {})[key] = text
            tables.pop(dotted, None)
    lines = [f"{k} = {v}" for k, v in top.items()]
    for name, body in tables.items():
        if name.split(".")[0] in top:
            continue
        lines.append(f"[{name}]")
        lines += [f"{json.dumps(k)} = {v}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


def _valid_scenario(rng: random.Random) -> dict:
    doc = {"controller": dict(rng.choice(VALID_CONTROLLERS)), "disturbance": dict(rng.choice(VALID_DISTURBANCES)),
           "sim": {"t_final": 0.02, "t_steady": 0.01}}
    if rng.random() < 0.25:
        doc["sim"]["engine"] = "mujoco"
        if rng.random() < 0.3:
            doc["sim"].update(control_mode="sampled", control_period=0.001)
    if rng.random() < 0.2:
        doc["plant"] = {"backlash": rng.choice([0.0, 0.002]), "k": rng.uniform(6.0, 11.0)}
    return doc


def _bytes_mutation(rng: random.Random, data: bytes) -> tuple[bytes, bool | None]:
    """Corrupt the file's bytes; returns (bytes, True when now certainly bad, None when
    what made it bad may have been cut or changed, False otherwise)."""
    op = rng.randrange(6)
    at = rng.randrange(len(data) + 1)
    if op == 0:
        return data[:at] + b"\xff\xfe" + data[at:], True
    if op == 1:
        return b"\xef\xbb\xbf" + data, False  # a BOM is accepted
    if op == 2:
        return data[:at], None
    if op == 3:
        return data[:at] + b"\x00" + data[at:], True
    if op == 4:
        return data + b"[controller]\nkind = \"spa\"\n", True  # a table defined twice
    return data[:at] + bytes([rng.randrange(32, 127)]) + data[at + 1:], None


def _odd_out(rng: random.Random, case: Path) -> tuple[str, bool]:
    """An --out that cannot be written or must not be replaced (always exit 2)."""
    blocker = case / "blocker.txt"
    blocker.write_text("a user's file", encoding="utf-8")
    foreign = case / "thesis"
    foreign.mkdir(exist_ok=True)
    (foreign / "thesis.tex").write_text("precious", encoding="utf-8")
    loop = case / "loop"
    if not os.path.lexists(loop):
        loop.symlink_to(loop)
    return rng.choice([str(blocker / "out"), str(blocker), "/proc/spa-mj-fuzz/out", str(foreign), "/", ".",
                       str(case / ("n" * 300)), str(case / "a\x00b"), "/sys/spa-mj-fuzz", str(loop),
                       str(loop / "out"), str(foreign / "thesis.tex" / "out")]), True


DIVERGING = [["--set", "controller={kind = \"pid\", kp = -50.0}", "--set", "sim.divergence_bound=100",
              "--set", "sim.t_final=2", "--set", "disturbance.kind=none", "--engine", "analytic"],
             ["--set", "sim.divergence_bound=0.1"]]


def _case_simulate(rng: random.Random, case: Path) -> tuple[list[str], bool]:
    doc = _valid_scenario(rng)
    raw, bad = {}, False
    if rng.random() < 0.3:  # a valid run, sometimes one that diverges (exit 1)
        f = case / "s.toml"
        f.write_text(_toml(doc), encoding="utf-8")
        return ["simulate", str(f), *TINY, *(rng.choice(DIVERGING) if rng.random() < 0.3 else []), "--no-plots",
                "--out", "res"], False
    for _ in range(rng.randrange(0, 3)):
        r = rng.random()
        if r < 0.6:
            raw[rng.choice(KEYS)] = rng.choice(ODD_TEXT)
        elif r < 0.8:
            raw[rng.choice(UNKNOWN_KEYS)] = "1.0"
            bad = True
        else:
            raw["deep." + "x" * rng.randrange(1, 4)] = DEEP
            bad = True
    data = _toml(doc, raw).encode("utf-8")
    if rng.random() < 0.3:
        data, b = _bytes_mutation(rng, data)
        bad = bad and b is not None or bool(b)
    f = case / rng.choice(["s.toml", "odd name é.toml", "-dash.toml", "s p a c e.toml"])
    f.write_bytes(data)
    path = str(f)
    if rng.random() < 0.08:
        path, bad = rng.choice([str(case), str(case / "missing.toml"), "/dev/zero", "/dev/null", "/proc/self/mem"]), True
    argv = ["simulate", path, *TINY]
    for _ in range(rng.randrange(0, 3)):
        r = rng.random()
        if r < 0.6:
            argv += ["--set", f"{rng.choice(KEYS)}={rng.choice(ODD_TEXT)}"]
        elif r < 0.8:
            argv += ["--set", f"{rng.choice(UNKNOWN_KEYS + BAD_KEY_SYNTAX)}=1"]
            bad = True
        else:
            argv += ["--set", rng.choice(["novalue", "sim.t_final", "=", "sim.t_final=1\n2"])]
            bad = True
    if rng.random() < 0.15:
        out, _ = _odd_out(rng, case)
        argv += ["--out", out]
        bad = True
    else:
        argv += ["--out", "res"]
    if rng.random() < 0.1:
        argv += [rng.choice(["--frobnicate", "--engine=bullet", "--engine", "--set"])]
        bad = True
    if rng.random() < 0.95:
        argv.append("--no-plots")
    return argv, bad


def _case_sweep(rng: random.Random, case: Path) -> tuple[list[str], bool]:
    base = case / "base.toml"
    base.write_text(_toml(_valid_scenario(rng)), encoding="utf-8")
    lines = ['base = "base.toml"', "[set]", '"sim.t_final" = 0.02', '"sim.t_steady" = 0.01']
    bad = False
    if rng.random() < 0.05:
        lines[0], bad = f"base = {json.dumps(rng.choice(['/dev/zero', '.', 'none.toml', 'sw.toml', '']))}", True
    r = rng.random()
    if r < 0.35:
        key = rng.choice(["plant.k", "reference.amplitude", "disturbance.amplitude", "controller.eps", "controller",
                          "disturbance"])
        vals = rng.choice(["[8.0, 9.0]", "[1.0]", rng.choice(ODD_TEXT), "[" + rng.choice(ODD_TEXT) + "]",
                           '[{kind = "lqr"}, {kind = "pid", kp = 40.0}]', '[{kind = "noise", dt = 1e-12}]'])
        lines += ["[grid]", f'"{key}" = {vals}']
    elif r < 0.6:
        n = rng.choice(["2", "1", "0", "-3", "1e12", "1000000000000", "10001", '"two"', "1" + "0" * 40])
        seed = rng.choice(["0", "7", "-1", "18446744073709551616", "1.5", "true"])
        lo_hi = rng.choice(["[8.0, 9.0]", "[6, inf]", "[9.0, 8.0]", "[nan, 1]", "[1]", '"wide"', "[-1e308, 1e308]",
                            "[0, 1" + "0" * 400 + "]"])
        lines += ["[random]", f"n = {n}", f"seed = {seed}", f'"plant.k" = {lo_hi}']
    else:
        bad = True
        lines += [rng.choice([
            "grid = [1, 2]", "random = 5", "[grid.plant]\nk = [8.0]", "[grid]\n\"plant.k\" = " + DEEP,
            "[grid]\n" + "".join(f'"k{i}" = [{", ".join(["1.0"] * 50)}]\n' for i in range(6)),
            "[grid]\n\"plant.k\" = [8.0]\n[random]\nn = 2", "bogus = 1\n[grid]\n\"plant.k\" = [8.0]",
            "[grid]\n\"plant.foo\" = [1.0]", "[grid]\n\"controller\" = [{kind = \"lqr\", kp = 1.0}]",
        ])]
    data = ("\n".join(lines) + "\n").encode("utf-8")
    if rng.random() < 0.2:
        data, b = _bytes_mutation(rng, data)
        bad = bad and b is not None or bool(b)
    f = case / "sw.toml"
    f.write_bytes(data)
    path = str(f)
    if rng.random() < 0.1:
        path, bad = rng.choice([str(case), str(case / "none.toml"), "/dev/zero", str(base)]), True
    argv = ["sweep", path]
    if rng.random() < 0.15:
        argv += ["--workers", rng.choice(["0", "-1", "65", "1" + "0" * 30, "x", "1.5", ""])]
        bad = True
    elif rng.random() < 0.05:
        argv += ["--workers", "2"]
    else:
        argv += ["--executor", "serial"]
    if rng.random() < 0.15:
        out, _ = _odd_out(rng, case)
        argv += ["--out", out]
        bad = True
    else:
        argv += ["--out", "study"]
    return argv, bad


def _case_other(rng: random.Random, case: Path) -> tuple[list[str], bool]:
    """reproduce and linearize with a bad input (their valid runs are too long for a fuzz case)."""
    if rng.random() < 0.5:
        out, _ = _odd_out(rng, case)
        return rng.choice([["reproduce", "--quick", "--no-plots", "--out", out],
                           ["reproduce", "--engine", rng.choice(["bullet", ""]), "--out", "r"]]), True
    argv = ["linearize", "--set", f"{rng.choice(UNKNOWN_KEYS + BAD_KEY_SYNTAX)}={rng.choice(ODD_TEXT)}"]
    return rng.choice([argv, ["linearize", str(case), "--json"], ["launch"], [], ["simulate", "--engine"]]), True


def _snapshot(root: Path) -> dict[str, str]:
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(dirpath) / name
            rel = p.relative_to(root).as_posix()
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() and not p.is_symlink() else "dir"
    return out


def _leftovers(root: Path, cwd: Path) -> list[str]:
    """Temporaries and claims anywhere under ``root``; a MuJoCo log in the working directory."""
    found = [f"{d}/{n}" for d, dirs, files in os.walk(root) for n in dirs + files
             if ".spa-mj-tmp-" in n or ".spa-mj-old-" in n or n.endswith(".spa-mj-lock")]
    return found + ([str(cwd / "MUJOCO_LOG.TXT")] if (cwd / "MUJOCO_LOG.TXT").exists() else [])


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore")
def test_fuzz_cli_never_gives_a_traceback(tmp_path, monkeypatch, capsys):
    rng = random.Random(SEED)
    makers = [_case_simulate] * 6 + [_case_sweep] * 3 + [_case_other]
    counts = {0: 0, 1: 0, 2: 0}
    for i in range(CASES):
        case = tmp_path / f"case{i:03d}"
        case.mkdir()
        argv, certainly_bad = rng.choice(makers)(rng, case)
        monkeypatch.chdir(case)
        before = _snapshot(case)
        rc = cli.main(argv)
        out, err = capsys.readouterr()
        what = f"case {i}: spa-mj {argv!r:.600} -> {rc}\nstderr: {err[:600]}"
        assert rc in (0, 1, 2), what
        counts[rc] += 1
        assert "Traceback" not in err and "internal error" not in err, what
        lines = err.strip().splitlines()
        if rc == 2:
            assert len(lines) == 1 and lines[0].startswith("spa-mj: error: "), what
            assert _snapshot(case) == before, what  # nothing written
        else:
            lines = [line for line in lines if not line.startswith("sweep: ")]  # the progress lines
            assert len(lines) <= 1, what
            assert not certainly_bad, what
        assert not _leftovers(tmp_path, case), (what, _leftovers(tmp_path, case))
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"case{i:03d}" for i in range(CASES)]
    print(f"fuzz: {CASES} cases, exit status counts {counts}")
    # the campaign exercised both sides: refusals and real (tiny) runs
    assert counts[2] > CASES / 3 and counts[0] > CASES / 10 and counts[1] > 0, counts
