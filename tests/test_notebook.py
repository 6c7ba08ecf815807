"""Execute notebooks/quickstart.ipynb so it never goes stale."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # jupyter client/zmq internals
def test_quickstart_notebook_runs(tmp_path):
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(ROOT / "notebooks" / "quickstart.ipynb", as_version=4)
    # run in a scratch folder next to a link to sample_data, so nothing is written to the repo
    (tmp_path / "sample_data").symlink_to(ROOT / "sample_data")
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    # the LISA map, MSD + Q(t) and a wavelet spectrum are shown inline
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3
    # and nothing is written: the scratch folder holds only the link to sample_data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sample_data"]
