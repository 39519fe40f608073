"""Figures written on every core (:func:`clustersync.figurefiles.write_figures`)."""

from __future__ import annotations

import hashlib

import pytest

from clustersync.errors import RangeError
from clustersync.figurefiles import write_figures
from clustersync.plotting import FIGURE_KINDS
from clustersync.sim import simulate

from conftest import assert_png, assert_svg, sc


@pytest.fixture(scope="module")
def result():
    return simulate(sc("s1", duration=4.0), record=True, progress=False)


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow  # forks a process pool and draws every figure twice: ~2 s
@pytest.mark.parametrize("kinds", [("paths", "sync_errors", "wheel_speeds"), None])
def test_workers_write_the_same_files_as_one_process(result, tmp_path, kinds):
    serial = write_figures(result, tmp_path / "one", kinds=kinds, workers=1)
    forked = write_figures(result, tmp_path / "two", kinds=kinds, workers=2)
    assert list(serial) == list(forked) == [f"{k}.{f}" for k in kinds or FIGURE_KINDS
                                            for f in ("png", "svg")]
    for name, path in forked.items():
        assert path.parent == tmp_path / "two"
        if name.endswith(".png"):
            assert_png(path)
            # Agg rasterises deterministically: a worker draws the very same pixels
            assert _digest(path) == _digest(serial[name]), name
        else:
            assert_svg(path)


@pytest.mark.slow  # draws two PDFs: ~0.6 s
def test_a_subset_and_a_format(result, tmp_path):
    out = write_figures(result, tmp_path, kinds=["paths", "velocities"], formats=["pdf"])
    assert list(out) == ["paths.pdf", "velocities.pdf"]
    assert all(p.read_bytes().startswith(b"%PDF") for p in out.values())


def test_a_figure_that_does_not_apply_raises_from_the_worker(result, tmp_path):
    with pytest.raises(RangeError, match="safety"):
        write_figures(result, tmp_path, kinds=["paths", "safety"], workers=2)


@pytest.mark.parametrize(("kw", "words"), [
    ({"kinds": ["paths", "bogus"]}, "unknown figure"),
    ({"formats": ["jpg"]}, "formats"),
    ({"dpi": 5}, "dpi"),
    ({"dpi": 150.0}, "dpi"),
    ({"workers": 0}, "workers"),
    ({"workers": True}, "workers"),
])
def test_bad_input_names_the_field(result, tmp_path, kw, words):
    with pytest.raises(RangeError, match=words):
        write_figures(result, tmp_path, **kw)
    assert not any(tmp_path.iterdir())


def test_an_unrecorded_result_is_refused(tmp_path):
    r = simulate(sc("s1", duration=1.0), record=False, progress=False)
    with pytest.raises(Exception, match="record"):
        write_figures(r, tmp_path)


def _write_in_daemon(result, out, queue):
    queue.put(sorted(write_figures(result, out, kinds=["paths", "velocities"])))


@pytest.mark.slow  # forks a process that draws: ~0.8 s
def test_a_daemonic_process_draws_them_itself(result, tmp_path):
    """A Dask or Pool worker is daemonic and may not fork workers: no error, same files."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_write_in_daemon, args=(result, tmp_path, queue), daemon=True)
    proc.start()
    names = queue.get(timeout=120)
    proc.join(timeout=60)
    assert proc.exitcode == 0
    assert names == ["paths.png", "paths.svg", "velocities.png", "velocities.svg"]
    assert_png(tmp_path / "paths.png")
