"""The README's set-up commands are what CI runs."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command_exactly():
    readme = (ROOT / "README.md").read_text().splitlines()
    commands = [line.strip() for line in readme if line.startswith("    ") and "pytest" in line]
    assert len(commands) == 1, commands
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert commands[0] in ci


def _teeter_commands(text: str) -> list[str]:
    """Every `teeter ...` command the text shows: inline code spans and indented code lines."""
    import re

    spans = re.findall(r"`(teeter [^`]+)`", text)
    spans += [line.strip() for line in text.splitlines() if line.startswith("    teeter ")]
    for line in text.splitlines():
        for part in re.split(r"&&|\|\s*$", line):
            part = part.strip().strip("$ ")
            if part.startswith("teeter ") and part not in spans and "`" not in part:
                spans.append(part)
    return [s.replace("\\|", "|") for s in spans]


def test_every_command_and_flag_the_readme_and_docs_show_exists():
    """A renamed subcommand or flag breaks this test until the docs say the new name."""
    from teeter.cli import build_parser

    parser = build_parser()

    def subparsers(p):
        found = [a.choices for a in p._actions if isinstance(getattr(a, "choices", None), dict)]
        return found[0] if found else {}

    checked = 0
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for command in _teeter_commands(doc.read_text()):
            words = command.replace("[", " ").replace("]", " ").split()[1:]
            if not words or not words[0].islower() or words[0].endswith(":"):
                continue  # a placeholder (COMMAND) or a program's output (teeter verify: ...)
            names = words[0].split("|")
            for name in names:
                here = parser
                path = [name]
                assert name in subparsers(here), f"{doc.name}: `{command}`: no subcommand {name!r}"
                here = subparsers(here)[name]
                rest = words[1:]
                if subparsers(here) and rest and rest[0].split("|")[0] in subparsers(here):
                    path.append(rest[0].split("|")[0])
                    here, rest = subparsers(here)[rest[0].split("|")[0]], rest[1:]
                flags = {s for a in here._actions for s in a.option_strings}
                for word in rest:
                    for flag in word.split("|"):
                        flag = flag.split("=")[0].rstrip(",.;:)")
                        if flag.startswith("--") and len(flag) > 2:
                            where = f"{doc.name}: `{command}`: teeter {' '.join(path)}"
                            assert flag in flags, f"{where} has no {flag}"
                            checked += 1
    assert checked > 50  # the docs show many flags; a parser that found none would be broken


def test_every_install_command_shown_names_an_extra_that_exists():
    """No `pip install 'teeter[...]'` (teeter is on no package index) and no extra pyproject lacks."""
    import re

    section = (
        (ROOT / "pyproject.toml").read_text().split("[project.optional-dependencies]")[1].split("\n[")[0]
    )
    extras = set(re.findall(r"^([a-z]+) = ", section, flags=re.M))
    assert {"test", "dask"} <= extras
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "src").rglob("*.py"))]
    for path in files:
        text = path.read_text()
        assert "teeter[" not in text, f"{path.name}: install from the checkout"
        for names in re.findall(r"pip install[^\n`]*?'\.\[([a-z,]+)\]'", text):
            assert set(names.split(",")) <= extras, f"{path.name}: no extra {names} in pyproject.toml"


def test_every_torch_load_refuses_pickled_code():
    # a checkpoint from a shared folder must never run code: torch.load only with weights_only=True
    loads = []
    for folder in ("src", "tests", "benchmarks"):
        for path in (p for p in (ROOT / folder).rglob("*.py") if p != Path(__file__).resolve()):
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if "torch.load(" in line and "def " not in line:
                    loads.append((path.relative_to(ROOT), n, line))
    assert loads, "no torch.load found: the scan is looking in the wrong place"
    unsafe = [f"{p}:{n}" for p, n, line in loads if "weights_only=True" not in line]
    assert not unsafe, f"torch.load without weights_only=True at {', '.join(unsafe)}"


@pytest.mark.slow
def test_the_browser_tests_skip_with_the_reason_where_chromium_is_missing_and_fail_where_ci_requires_it(
    tmp_path: Path,
) -> None:
    env = {**os.environ, "TEETER_CHROMIUM": str(tmp_path / "no-chromium")}
    env.pop("TEETER_REQUIRE_BROWSER", None)
    args = [
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-rs",
        "-p",
        "no:cacheprovider",
        "tests/test_study_browser.py",
    ]
    skipped = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert skipped.returncode in (0, 5) and "1 skipped" in skipped.stdout, skipped.stdout  # 5: none ran
    assert "need Debian's chromium" in skipped.stdout
    required = subprocess.run(
        args,
        cwd=ROOT,
        env={**env, "TEETER_REQUIRE_BROWSER": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert required.returncode not in (0, 5) and "need Debian's chromium" in required.stdout


def _lint_imports(root: Path, src: Path) -> subprocess.CompletedProcess:
    """lint-imports with ``root``'s pyproject.toml over the package in ``src``."""
    exe = Path(sys.executable).with_name("lint-imports")
    command = [str(exe)] if exe.exists() else ["lint-imports"]
    env = {**os.environ, "PYTHONPATH": str(src)}
    return subprocess.run(
        [*command, "--no-cache"], cwd=root, env=env, capture_output=True, text=True, timeout=300
    )


def test_the_stages_import_one_way_and_one_upward_import_breaks_the_contract(tmp_path: Path) -> None:
    kept = _lint_imports(ROOT, ROOT / "src")
    assert kept.returncode == 0, kept.stdout[-3000:]
    assert "BROKEN" not in kept.stdout and "KEPT" in kept.stdout
    copy = tmp_path / "repo"
    (copy / "src").mkdir(parents=True)
    shutil.copy(ROOT / "pyproject.toml", copy / "pyproject.toml")
    shutil.copytree(ROOT / "src" / "teeter", copy / "src" / "teeter", ignore=shutil.ignore_patterns("*.pt"))
    scenes = copy / "src" / "teeter" / "scene" / "tower.py"
    scenes.write_text(
        scenes.read_text() + "\n\ndef _up():\n    from teeter.data import dataset  # reaching up\n"
    )
    broken = _lint_imports(copy, copy / "src")
    assert (
        broken.returncode != 0
        and "teeter.scene is not allowed to import teeter.data" in broken.stdout
        and "teeter.scene.tower -> teeter.data.dataset" in broken.stdout
    )


def test_every_module_has_its_place_in_the_layers() -> None:
    """No module left flat in the package; each stage a layer of the contract and a row of
    docs/architecture.md's map naming every module it holds (the command line and the study, which
    hold one module per command or page, name theirs in the module table)."""
    tomllib = pytest.importorskip("tomllib")

    contract = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"][0]
    placed = {m.strip() for layer in contract["layers"] for m in layer.replace("|", ":").split(":")}
    package = ROOT / "src" / "teeter"
    assert {p.name for p in package.glob("*.py")} == {"__init__.py", "__main__.py"}, (
        "a module belongs in the subpackage of its stage"
    )
    stages = {p.name for p in package.iterdir() if (p / "__init__.py").is_file()}
    assert {f"teeter.{s}" for s in stages} == placed, "a new stage needs its layer in pyproject.toml"
    table = (
        (ROOT / "docs" / "architecture.md")
        .read_text()
        .split("| layer | package | modules | holds |")[1]
        .split("\n\n")[0]
    )
    rows = {row.split("|")[2].strip().strip("`"): row for row in table.splitlines()[2:]}
    assert set(rows) == {f"teeter.{s}" for s in stages}
    for stage in stages - {"cli", "study"}:
        held = {p.stem for p in (package / stage).glob("*.py") if p.stem != "__init__"}
        held |= {f"{p.name}/" for p in (package / stage).iterdir() if (p / "__init__.py").is_file()}
        assert {m for m in held if f"`{m}`" not in rows[f"teeter.{stage}"]} == set(), stage


def test_every_old_flat_path_still_imports_the_module_at_its_new_home_with_a_warning() -> None:
    code = (
        "import importlib, json, sys, warnings\n"
        "from teeter.base.moved import MOVED\n"
        "out = {}\n"
        "for old, new in MOVED.items():\n"
        "    with warnings.catch_warnings(record=True) as caught:\n"
        "        warnings.simplefilter('always')\n"
        "        module = importlib.import_module(f'teeter.{old}')\n"
        "    said = [str(w.message) for w in caught if w.category is DeprecationWarning]\n"
        "    out[old] = [module is sys.modules[f'teeter.{new}'], said]\n"
        "from teeter.scoring import wilson\n"
        "from teeter.judge.scoring import wilson as home\n"
        "out['from-import'] = wilson is home\n"
        "print(json.dumps(out))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    out = json.loads(done.stdout)
    assert out.pop("from-import") is True
    for old, (same, said) in out.items():
        assert same, old
        assert len(said) == 1 and said[0].startswith(f"teeter.{old} moved to teeter."), (old, said)


def test_a_results_file_carries_what_made_it_beside_its_numbers(tmp_path: Path) -> None:
    from teeter.base.json_files import MadeBy, write_results

    made = MadeBy.now("teeter score p.csv --data D", {"sizes": (64, 128)}, "numpy")
    stale = {"accuracy": 0.8, "command": "an older command", "versions": {}}
    record = write_results(tmp_path / "results.json", stale, made)
    assert json.loads((tmp_path / "results.json").read_text()) == record
    assert record["accuracy"] == 0.8 and record["command"] == made.command
    assert record["parameters"] == {"sizes": [64, 128]}  # as JSON holds them, so a reread compares equal
    assert record["versions"]["numpy"] and "git" in record["versions"]
    assert MadeBy.of(record) == made
