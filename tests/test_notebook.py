"""docs/notebooks/quickstart.ipynb, committed clean and run top to bottom in a real kernel, and
teeter's figures, which leave a notebook's plotting alone."""

import os
import re
import subprocess
import sys
from pathlib import Path

import nbclient
import nbformat
import pandas as pd
import pytest

import teeter

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "docs" / "notebooks" / "quickstart.ipynb"
PNG = b"\x89PNG\r\n\x1a\n"


def run_notebook(path: Path, workdir: Path) -> nbformat.NotebookNode:
    """Execute the notebook at ``path`` with ``workdir`` as its working folder, in a python3 kernel
    that imports the teeter these tests import; a failing cell fails the test, naming the cell."""
    nb = nbformat.read(path, as_version=4)
    package_root = str(Path(teeter.__file__).resolve().parents[1])
    paths = [package_root, os.environ.get("PYTHONPATH")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in paths if p)}
    client = nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(workdir)}}
    )
    try:
        client.execute(env=env)
    except nbclient.exceptions.CellExecutionError as e:
        pytest.fail(f"{path.name}: {failed_cell(nb)} failed: {e.ename}: {e.evalue}", pytrace=False)
    return nb


def failed_cell(nb: nbformat.NotebookNode) -> str:
    """'cell N (under "## heading"): first line' for the code cell whose output is an error."""
    heading = "the top"
    for number, cell in enumerate(nb.cells, 1):
        if cell.cell_type == "markdown" and cell.source.startswith("#"):
            heading = f'"{cell.source.splitlines()[0]}"'
        if cell.cell_type == "code" and any(o.output_type == "error" for o in cell.outputs):
            return f"cell {number} (under {heading}): {cell.source.splitlines()[0]}"
    return "a cell"


def images(cell: nbformat.NotebookNode) -> int:
    return sum("image/png" in o.get("data", {}) for o in cell.outputs)


def section(nb: nbformat.NotebookNode, heading: str) -> nbformat.NotebookNode:
    """The first code cell after the markdown cell that opens with ``heading``."""
    cells = nb.cells
    start = next(i for i, c in enumerate(cells) if c.cell_type == "markdown" and c.source.startswith(heading))
    return next(c for c in cells[start + 1 :] if c.cell_type == "code")


def test_the_committed_notebook_has_no_outputs_and_a_python3_kernel() -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata.kernelspec.name == "python3"
    code = {i: c for i, c in enumerate(nb.cells, 1) if c.cell_type == "code"}
    assert code
    stored = [i for i, c in code.items() if c.outputs or c.execution_count]
    assert stored == [], f"cells {stored} keep outputs; clear them before committing"


@pytest.mark.slow
def test_teeters_figures_leave_the_callers_matplotlib_backend(data: Path, tmp_path: Path) -> None:
    """A notebook's inline backend must survive teeter drawing a figure, or every plot after it
    stays blank: the figures are drawn without pyplot, so the backend the caller chose stays."""
    code = f"""
import matplotlib, matplotlib.pyplot as plt, pandas as pd, teeter
from pathlib import Path
matplotlib.use("svg")
data, out = Path({str(data)!r}), Path({str(tmp_path)!r})
teeter.data.views.contact_sheets(data, out / "sheets")
teeter.data.views.examples(data, out / "examples.png")
index = teeter.load_index(data)
teeter.data.views.show_dataset_scene(data, index[~index["stable"]]["scene_id"].iloc[0], out / "show.png")
table = teeter.judge.psychometric.curve(list(index["margin"]), [0.5] * len(index), list(~index["stable"]))
teeter.judge.psychometric.plot({{"half": table}}, out / "psychometric.png", "t")
print(matplotlib.get_backend())
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "svg"
    drawn = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.png"))
    assert {"examples.png", "show.png", "psychometric.png"} <= set(drawn)
    assert len([p for p in drawn if p.startswith("sheets/")]) == 2
    assert all((tmp_path / p).read_bytes().startswith(PNG) for p in drawn)


@pytest.mark.slow
def test_a_failing_cell_is_named(tmp_path: Path) -> None:
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [
        nbformat.v4.new_markdown_cell("## Fine"),
        nbformat.v4.new_code_cell("x = 1"),
        nbformat.v4.new_markdown_cell("## Broken"),
        nbformat.v4.new_code_cell("y = x / 0\nprint('never')"),
        nbformat.v4.new_code_cell("z = 2"),
    ]
    path = tmp_path / "broken.ipynb"
    nbformat.write(nb, path)
    with pytest.raises(pytest.fail.Exception) as failed:
        run_notebook(path, tmp_path)
    assert str(failed.value) == (
        'broken.ipynb: cell 4 (under "## Broken"): y = x / 0 failed: ZeroDivisionError: division by zero'
    )


@pytest.mark.slow
def test_the_quickstart_notebook_runs_top_to_bottom(tmp_path: Path) -> None:
    nb = run_notebook(NOTEBOOK, tmp_path)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count for c in code)
    out = tmp_path / "quickstart"

    index = teeter.load_index(out / "data")
    groups = list(dict.fromkeys(index["group"]))
    assert len(groups) >= 2 and set(index["split"]) == {"train", "test"}
    assert sorted(p.stem for p in (out / "sheets").glob("*.png")) == sorted(groups)
    assert images(section(nb, "## Look at the pictures")) == len(groups)
    fall = section(nb, "## Watch a tower fall")
    assert images(fall) == 1  # the strip
    html = "".join(o.get("data", {}).get("text/html", "") for o in fall.outputs)
    frames = int(re.search(r": (\d+) frames", "".join(o.get("text", "") for o in fall.outputs)).group(1))
    import av

    with av.open(str(out / "fall.mp4")) as movie:
        decoded = [f.to_ndarray(format="rgb24") for f in movie.decode(video=0)]
    assert "<video" in html and frames == len(decoded) > 1 and decoded[0].shape == (128, 128, 3)
    assert (out / "run" / "best.pt").is_file()

    predictions = pd.read_csv(out / "run" / "predictions.csv")
    assert len(predictions) == (index["split"] == "test").sum()
    printed = "".join(o.get("text", "") for o in section(nb, "## Score it").outputs)
    accuracy = float(re.search(r"test accuracy: ([0-9.]+)", printed).group(1))
    right = (predictions["p_fall"] >= 0.5) != predictions["stable"].astype(bool)
    assert 0 <= accuracy <= 1 and accuracy == pytest.approx(right.mean(), abs=5e-5)
    assert (out / "score" / "report.md").is_file()

    assert (out / "psychometric.png").read_bytes().startswith(PNG)
    assert images(section(nb, "## The psychometric curve")) == 1


def test_the_docs_run_the_notebook_with_this_files_test() -> None:
    """The README and docs/index.md give one command, and it selects the test that runs the notebook."""
    shown = {
        page: re.findall(r"`(python3 -m pytest[^`]*test_notebook\.py[^`]*)`", (ROOT / page).read_text())
        for page in ("README.md", "docs/index.md")
    }
    commands = {c for found in shown.values() for c in found}
    assert all(shown.values()) and len(commands) == 1, shown
    keyword = re.search(r"-k (\w+)", commands.pop()).group(1)
    selected = [name for name in globals() if name.startswith("test_") and keyword in name]
    assert selected == ["test_the_quickstart_notebook_runs_top_to_bottom"]
