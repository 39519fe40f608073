"""The one compile policy for every numba kernel of the package (internal).

``cache=True`` keeps compiled code in ``__pycache__`` between processes.
``error_model="numpy"`` makes a division by zero give inf/NaN instead of raising, which
drops a branch from every division (the controller step runs 1.5× faster); inputs are
validated at the public edges, so kernels never see the singular cases.

Inlining. ``inline="always"`` asks LLVM to inline the kernel (numba's ``forceinline``):
numba compiles and caches it once, alone, and its callers link its optimized IR. It is built
without the CPython and cfunc entry points, which no caller uses and which cost a fifth of
the compile; a call from Python runs a twin that has them (:class:`_Inlined`). numba's own
``inline="always"`` (here ``inline="numba"``) instead pastes the callee's IR into every call
site and types it again there, nested: with the whole closed loop inlined that way the
engine took 200 s to compile (docs/performance.md, "Cold start"), and every edit paid it
again. ``inline="numba"`` is kept for the engine's thin stage wrappers, whose own bodies are
small and whose callees are compiled kernels.

A cold cache (first run of an install, or after a source change) means ~15 s of
compiling: :func:`clustersync.sim.warm_up` detects it (:func:`cold_kernels`) and says so
with a progress bar (:func:`compile_notice`).
"""

from __future__ import annotations

import hashlib
import os
import sys
import threading
import types
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from numba import njit
from numba.core import cgutils
from numba.core import event as ev
from numba.core import types as nbtypes
from numba.core.dispatcher import Dispatcher
from numba.core.registry import CPUDispatcher
from numba.extending import intrinsic

if TYPE_CHECKING:  # pragma: no cover
    pass

_PKG = Path(__file__).resolve().parent


def _kernel_sources() -> list[Path]:
    """The package's source files that define kernels (``_jit.py`` itself included)."""
    return [f for f in sorted(_PKG.rglob("*.py"))  # subpackages (physics, hardware) too
            if f.name == "_jit.py" or b"_jit import kernel" in f.read_bytes()]


def _cache_dirs(sources: Iterable[Path]) -> list[Path]:
    """The directories where numba keeps the cache files of ``sources``, made if missing.

    numba's locators, in its order: ``NUMBA_CACHE_DIR`` when set (one subdirectory per source
    directory), else ``__pycache__`` beside the sources when it can write there, else the
    user-wide cache directory (a read-only install).
    """
    from numba.core import caching, config

    found = []
    for folder in sorted({f.parent for f in sources}):
        probe = str(folder / "_.py")  # the subpath depends on the directory alone
        sub = caching.UserProvidedCacheLocator.get_suitable_cache_subpath(probe)
        if config.CACHE_DIR:
            candidates = [Path(config.CACHE_DIR) / sub]
        else:
            user = caching.AppDirs(appname="numba", appauthor=False).user_cache_dir
            candidates = [folder / "__pycache__", Path(user) / sub]
        for place in candidates:
            try:
                place.mkdir(parents=True, exist_ok=True)
                if os.access(place, os.W_OK):
                    found.append(place)
                    break
            except OSError:
                continue
    return found


def _invalidate_stale_cache() -> None:
    """Drop numba's cache files of the package when any of its kernel sources changed.

    numba keys a cached function by its own file's timestamp only, but our kernels inline
    kernels of other files: after an edit (or a ``git pull``) to one file, a dependent
    kernel could load stale machine code. A stamp of every kernel source's hash, kept in
    each cache directory numba may use (``NUMBA_CACHE_DIR`` included), guards it.
    """
    sources = _kernel_sources()
    digest = hashlib.sha256()
    for f in sources:
        digest.update(str(f.relative_to(_PKG)).encode())
        digest.update(f.read_bytes())
    for folder in _cache_dirs(sources):
        stamp = folder / "numba-sources.sha256"
        try:
            if stamp.exists() and stamp.read_text() == digest.hexdigest():
                continue
            for cached in [*folder.glob("*.nbi"), *folder.glob("*.nbc")]:
                cached.unlink(missing_ok=True)
            stamp.write_text(digest.hexdigest())
        except OSError:  # unwritable after all: numba then compiles in memory
            pass


_invalidate_stale_cache()


def kernel(fn=None, **options):
    """Compile ``fn`` with the package policy; usable as ``@kernel`` or ``@kernel(...)``.

    Parameters
    ----------
    fn : callable, optional
        The function (when used without arguments).
    **options
        Extra numba options (``parallel=True``, ...), and ``inline``: ``"always"`` for
        LLVM's inlining (the kernel is compiled once, alone), ``"numba"`` for numba's (its
        IR is pasted into each caller; for thin wrappers only).

    Returns
    -------
    numba dispatcher, or a decorator
    """
    opts = {"cache": True, "error_model": "numpy", **options}
    inline = opts.pop("inline", "never")
    if inline == "numba":
        opts["inline"] = "always"
    else:  # explicit, so that no kernel inherits it from the caller it is compiled for
        opts["forceinline"] = inline == "always"

    def build(f):
        return _register(_Inlined.make(f, opts) if inline == "always" else njit(**opts)(f))

    return build if fn is None else build(fn)


class _Inlined(CPUDispatcher):
    """A kernel LLVM inlines into its callers, compiled without a Python entry point.

    The CPython and cfunc wrappers are a third of a small kernel's compile time and its
    callers never use them. A call from Python goes to a twin of the same function (the
    name + ``__py``, compiled and cached apart) that has them.
    """

    @classmethod
    def make(cls, func, opts: dict):
        opts = dict(opts)
        cache = opts.pop("cache", False)
        disp = cls(py_func=func, locals={}, targetoptions={
            "nopython": True, "no_cpython_wrapper": True, "no_cfunc_wrapper": True, **opts})
        disp._twin_options = {**opts, "cache": cache, "forceinline": False}
        if cache:
            disp.enable_caching()
        return disp

    def __call__(self, *args, **kwargs):
        twin = self.__dict__.get("_twin")
        if twin is None:
            twin = self._twin = _register(njit(**self._twin_options)(
                _renamed(self.py_func, self.py_func.__name__ + "__py")))
        return twin(*args, **kwargs)


def _renamed(func, name: str):
    """The same function under another name: numba's on-disk cache keys entries by the
    function's qualified name and signature, not by the compile flags, so two builds of
    one source need distinct names or they overwrite each other."""
    f = types.FunctionType(func.__code__, func.__globals__, name, func.__defaults__,
                           func.__closure__)
    f.__qualname__ = name
    f.__module__ = func.__module__
    f.__doc__ = func.__doc__
    return f


# ---------------------------------------------------------------------------------------
# the first-run compile notice: a cold cache costs ~15 s of silence otherwise

KERNELS: list[Dispatcher] = []  # every dispatcher made by :func:`kernel`, in import order
_KERNEL_IDS: set[int] = set()  # their ids: tells our compiles from numba's internal ones
COMPILE_ESTIMATE = "about 10 s"  # measured: 9.5–10.5 s of warm_up, 2 quiet cores
NOTICE = "compiling the numba kernels once for this install ({estimate})"


def _register(disp: Dispatcher) -> Dispatcher:
    KERNELS.append(disp)
    _KERNEL_IDS.add(id(disp))
    return disp


def _name(disp: Dispatcher) -> str:
    return f"{disp.py_func.__module__.rpartition('.')[2]}.{disp.py_func.__name__}"


def _compiled_alone(disp: Dispatcher) -> bool:
    """False for ``inline="numba"`` kernels: numba inlines them, never compiles them alone."""
    return disp.targetoptions.get("inline", "never") != "always"


def is_cached(disp: Dispatcher) -> bool:
    """Whether numba's on-disk cache holds a usable entry for a kernel.

    numba's index (``<module>.<function>-<line>.py<XY>.nbi``, in ``__pycache__`` or under
    ``NUMBA_CACHE_DIR``) counts only if it is present, of this numba version and stamped
    with the source file's current mtime and size; otherwise numba ignores it and compiles.

    Parameters
    ----------
    disp : numba dispatcher
        A kernel.

    Returns
    -------
    bool
        True also for kernels that are always inlined (they have no entry of their own).
    """
    if not _compiled_alone(disp) or disp.overloads:  # inlined, or already in memory
        return True
    try:
        return bool(disp._cache._cache_file._load_index())  # numba's own freshness checks
    except Exception:  # numba internals moved, or an unreadable index: assume a compile
        return False


def _reachable(roots: Iterable[object], exclude: Iterable[object] = ()) -> list[Dispatcher]:
    """Kernels that ``roots`` (package functions or kernels) may call, transitively.

    A walk over the names each function's bytecode uses (``E.run_steps`` counts through
    the module ``E``); it may overshoot (a branch never taken) but misses no direct call.
    The walk does not enter ``exclude`` (kernels a run will not compile, e.g. the safety
    filter's when no run filters).
    """
    seen: set[int] = {id(x) for x in exclude}
    found: list[Dispatcher] = []
    stack = list(roots)

    def visit(code: types.CodeType, glb: dict) -> None:
        names = set(code.co_names)
        for nm in names:
            obj = glb.get(nm)
            if isinstance(obj, types.ModuleType) and obj.__name__.startswith(__package__):
                stack.extend(getattr(obj, a) for a in names if hasattr(obj, a))
            elif obj is not None:
                stack.append(obj)
        for c in code.co_consts:  # nested functions and closures
            if isinstance(c, types.CodeType):
                visit(c, glb)

    while stack:
        obj = stack.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if isinstance(obj, Dispatcher):
            found.append(obj)
            obj = obj.py_func
        if isinstance(obj, type) and obj.__module__.startswith(__package__):
            for member in vars(obj).values():  # methods and properties (Scenario.robot ...)
                stack.append(member.fget if isinstance(member, property) else
                             getattr(member, "__func__", member))
        elif isinstance(obj, types.FunctionType) and obj.__module__.startswith(__package__):
            visit(obj.__code__, obj.__globals__)
    return found


def cold_kernels(roots: Iterable[object], parallel: bool = False,
                 exclude: Iterable[object] = ()) -> list[str]:
    """Kernels a simulation would compile now: no usable on-disk cache entry.

    Parameters
    ----------
    roots : iterable
        Entry points (package functions or kernels), e.g. :func:`clustersync.sim.simulate`.
    parallel : bool
        Count the ``parallel=True`` kernels (batches of ≥ 64 runs use them).
    exclude : iterable
        Kernels not to count, nor what only they call.

    Returns
    -------
    list of str
        ``"module.function"`` of each cold kernel; empty when the cache is warm.
    """
    return [_name(d) for d in _reachable(roots, exclude)
            if (parallel or not d.targetoptions.get("parallel")) and not is_cached(d)]


class _CompileListener(ev.Listener):
    """Counts the package's kernel compiles; prints the notice at the first one."""

    def __init__(self, total: int | None, progress: bool, stream: TextIO) -> None:
        self.total, self.progress, self.stream = total, progress, stream
        self.compiled: list[str] = []
        self.bar = None
        self._active: list[str] = []
        self._ticker: threading.Thread | None = None
        self._stop = threading.Event()

    @staticmethod
    def _ours(event: ev.Event) -> Dispatcher | None:
        """The kernel compiled, if it is one of :func:`kernel`'s (not a numba internal)."""
        disp = event.data.get("dispatcher") if isinstance(event.data, dict) else None
        return disp if id(disp) in _KERNEL_IDS else None

    def on_start(self, event: ev.Event) -> None:
        disp = self._ours(event)
        if disp is None:
            return
        if not self._active and not self.compiled and self.bar is None:
            self._open()
        self._active.append(_name(disp))  # compiles nest: a kernel compiles its callees
        self._show()

    def on_end(self, event: ev.Event) -> None:
        disp = self._ours(event)
        if disp is None:
            return
        self.compiled.append(self._active.pop() if self._active else _name(disp))
        if self.bar is not None:
            if self.bar.total is not None and self.bar.n + 1 > self.bar.total:
                self.bar.total = self.bar.n + 1  # the walk undercounted: grow, never overflow
            self.bar.update(1)
            self._show()

    def _show(self) -> None:
        if self.bar is not None and self._active:
            self.bar.set_postfix_str(self._active[0], refresh=True)  # the outermost one

    def _open(self) -> None:
        print(NOTICE.format(estimate=COMPILE_ESTIMATE) + "…", file=self.stream, flush=True)
        if not self.progress:
            return
        from tqdm.auto import tqdm

        self.bar = tqdm(total=self.total, desc="compiling", unit="kernel", file=self.stream,
                        bar_format="{desc}: {bar} {n_fmt}/{total_fmt} kernels "
                                   "[{elapsed}]{postfix}" if self.total else None)
        # one kernel (the engine's step loop) takes most of the time: keep the clock moving
        self._ticker = threading.Thread(target=self._tick, daemon=True)
        self._ticker.start()

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            self.bar.refresh()

    def close(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        if self.bar is not None:
            self.bar.total = self.bar.n  # the walk may overshoot (branches not taken)
            self.bar.set_postfix_str("done", refresh=False)
            self.bar.close()


@contextmanager
def compile_notice(total: int | None = None, *, progress: bool | None = None,
                   stream: TextIO | None = None) -> Iterator[list[str]]:
    """Announce, and show the progress of, numba compiles that happen inside the block.

    Nothing is printed unless a package kernel actually compiles (a warm cache loads
    silently); then one line says so, followed by a bar over the kernels compiled.

    Parameters
    ----------
    total : int, optional
        Expected number of kernels (the bar's length); unknown if None.
    progress : bool, optional
        Show the bar; default when ``stream`` is a terminal. The notice line is printed
        either way.
    stream : text file, optional
        Where to write; default ``sys.stderr``.

    Yields
    ------
    list of str
        Filled with the ``"module.function"`` of each kernel compiled in the block.
    """
    stream = sys.stderr if stream is None else stream
    if progress is None:
        progress = bool(getattr(stream, "isatty", lambda: False)())
    listener = _CompileListener(total, progress, stream)
    ev.register("numba:compile", listener)
    try:
        yield listener.compiled
    finally:
        ev.unregister("numba:compile", listener)
        listener.close()


@contextmanager
def cache_from(kernels: Iterable[Dispatcher], alive) -> Iterator[None]:
    """Inside the block, a cold cache entry of one of ``kernels`` is waited for while
    ``alive()`` says another process is compiling it, instead of compiled here.

    numba looks in its on-disk cache once, before it compiles a signature; this makes that
    look wait (polling every 20 ms) for the entry a second process writes
    (:func:`clustersync.engine.precompile_tail`), and give up as soon as that process has
    ended. An entry it never writes costs the wait for its end, never a wrong kernel:
    numba's own index checks (signature, source stamp, numba version) decide what loads.

    Parameters
    ----------
    kernels : iterable of numba dispatchers
        Kernels the other process compiles.
    alive : callable returning bool
        Whether it is still running.
    """
    import time

    patched = []
    for disp in kernels:
        cache = getattr(disp, "_cache", None)
        load = getattr(cache, "load_overload", None)
        if load is None or type(cache).__name__ == "NullCache":
            continue

        def waiting(sig, target_context, _load=load):
            cres = _load(sig, target_context)
            while cres is None and alive():
                time.sleep(0.02)
                cres = _load(sig, target_context)
            return cres

        cache.load_overload = waiting  # shadows the method on this instance only
        patched.append(cache)
    try:
        yield
    finally:
        for cache in patched:
            del cache.load_overload


def _detach(context, builder, ty, value):
    """``value`` (of numba type ``ty``) with every array's meminfo and parent set to NULL."""
    if isinstance(ty, nbtypes.Array):
        ary = context.make_array(ty)(context, builder, value=value)
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()
    if isinstance(ty, nbtypes.BaseTuple):  # NamedTuples of arrays (EngineState, ...)
        for i, member in enumerate(ty):
            item = _detach(context, builder, member, builder.extract_value(value, i))
            value = builder.insert_value(value, item, i)
    return value


@intrinsic
def borrowed(typingctx, x):
    """``x`` (an array, or a tuple of arrays and tuples) as borrowed views (kernel only).

    The same data, shapes and strides, without a reference count: meminfo NULL, as numba's
    parallel gufuncs pass arrays to their bodies. A counted array costs an atomic increment
    and decrement for every view, NamedTuple attribute and call argument taken from it (NRT
    skips both for NULL): the engine's step ran 2× slower, and 14 of them made up 190 of the
    200 ns of a QP call with nothing to solve. Only for arrays someone else keeps alive
    while the views are used (the arguments of the calling kernel); never return a borrowed
    view to Python.
    """
    def codegen(context, builder, signature, args):
        return _detach(context, builder, x, args[0])
    return x(x), codegen


@intrinsic
def fetch_add(typingctx, counter, index, value):
    """``counter[index] += value`` as one atomic operation; the value before (kernel only).

    ``counter`` is a 1-D int64 array shared by the threads of a parallel loop, which claim
    work by it: each call hands out a different count, whichever thread asks first.
    ``index`` is not checked against the array's length.
    """
    if not (isinstance(counter, nbtypes.Array) and counter.dtype == nbtypes.int64
            and counter.ndim == 1 and isinstance(index, nbtypes.Integer)
            and isinstance(value, nbtypes.Integer)):
        return None

    def codegen(context, builder, signature, args):
        aryty, idxty, valty = signature.args
        ary = context.make_array(aryty)(context, builder, value=args[0])
        idx = context.cast(builder, args[1], idxty, nbtypes.intp)
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [idx], wraparound=False)
        inc = context.cast(builder, args[2], valty, nbtypes.int64)
        return builder.atomic_rmw("add", ptr, inc, "monotonic")
    return nbtypes.int64(counter, index, value), codegen
