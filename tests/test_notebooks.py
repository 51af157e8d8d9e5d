"""Execute notebooks/explore.ipynb at smoke size (JAXDEM_NOTEBOOK_SMOKE=1).

Needs the dev dependencies nbclient, nbformat and ipykernel (a Jupyter kernel);
without them the test is skipped with the reason.  The committed notebook must
carry no outputs (it is executed here, not stored executed).
"""

import json
import pathlib

import pytest

NOTEBOOK = pathlib.Path(__file__).resolve().parents[1] / "notebooks" / "explore.ipynb"


def test_notebook_is_committed_without_outputs():
    nb = json.loads(NOTEBOOK.read_text())
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] == "code":
            assert cell.get("outputs", []) == [], f"cell {i} has outputs: clear them before committing"
            assert cell.get("execution_count") is None, f"cell {i} has an execution count"


def test_explore_notebook_runs_at_smoke_size(monkeypatch, fast_compile_env):
    nbformat = pytest.importorskip("nbformat", reason="needs nbformat (dev dependency)")
    nbclient = pytest.importorskip("nbclient", reason="needs nbclient (dev dependency)")
    pytest.importorskip("ipykernel", reason="needs ipykernel (dev dependency: the python3 kernel)")
    from jupyter_client.kernelspec import NoSuchKernel

    nb = nbformat.read(str(NOTEBOOK), as_version=4)
    monkeypatch.setenv("JAXDEM_NOTEBOOK_SMOKE", "1")
    if "XLA_FLAGS" in fast_compile_env:              # the kernel compiles as the suite does
        monkeypatch.setenv("XLA_FLAGS", fast_compile_env["XLA_FLAGS"])
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel uses its inline backend
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    try:
        client.execute()
    except NoSuchKernel as exc:  # ipykernel importable but its kernelspec not installed
        pytest.skip(f"no python3 Jupyter kernel ({exc}); install ipykernel into this environment")
    errors = [out for cell in nb.cells if cell.cell_type == "code"
              for out in cell.get("outputs", []) if out.get("output_type") == "error"]
    assert not errors
    # the smoke run printed its sizes and drew figures
    text = "".join(out.get("text", "") for cell in nb.cells if cell.cell_type == "code"
                   for out in cell.get("outputs", []) if out.get("output_type") == "stream")
    assert "smoke run: True" in text
    images = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.get("outputs", [])
              if "image/png" in out.get("data", {})]
    assert len(images) >= 3
