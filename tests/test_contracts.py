"""Contract tests: the public API is documented in numpydoc form, and the documentation
agrees with the code; docstring examples run.

Public means: every module of the package whose dotted name has no part starting with
``_`` (``clustersync.hardware.*`` included), and in it every function and class listed in
its ``__all__`` or defined there under a name not starting with ``_``, and every public
method and property a public class defines itself.

The docstrings are parsed, not searched for substrings: a section is a header line from
numpydoc's list followed by a dashed underline of the same length; an entry of
``Parameters``/``Attributes`` is an unindented line ``name : type`` (or ``a, b : type``,
or a bare ``name``), its description indented below it.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import doctest
import importlib
import inspect
import pkgutil
import re
import textwrap

import pytest

import clustersync

MODULES = [m.name for m in pkgutil.iter_modules(clustersync.__path__) if not m.name.startswith("_")]
ALL_MODULES = ["clustersync", *(
    m.name for m in pkgutil.walk_packages(clustersync.__path__, "clustersync.")
    if not any(part.startswith("_") for part in m.name.split(".")[1:]))]

SECTIONS = ("Parameters", "Attributes", "Methods", "Returns", "Yields", "Receives",
            "Other Parameters", "Raises", "Warns", "Warnings", "See Also", "Notes",
            "References", "Examples")
_DASHES = re.compile(r"-{3,}")
_NAME = r"\*{0,2}[A-Za-z_]\w*"
_ENTRY = re.compile(rf"(?P<names>{_NAME}(?:, {_NAME})*)(?: : (?P<type>\S.*))?")
_UNDERLINED_LOOKALIKE = re.compile(r"(Parameters?|Params|Arguments|Args|Returns?|Attributes"
                                   r"|Raises|Yields|Examples?|Notes?)\s*:?")

# ---------------------------------------------------------------------------------------
# Known docstring defects in src, one entry per (object, defect) exactly as reported by
# _defects(). This list must only ever SHRINK: fix the docstring, then delete its entry
# (the test fails on an entry that is no longer a defect). Never add to it.
KNOWN_DOCSTRING_DEFECTS: dict[str, tuple[str, ...]] = {
    "clustersync.angles.wrap": (
        "no Parameters section (signature: a)",
        "no Returns (or Yields) section",
    ),
    "clustersync.cli.commands.cmd_compare": (
        "no Parameters section (signature: args)",
        "no Returns (or Yields) section",
    ),
    "clustersync.cli.commands.cmd_gains": (
        "no Parameters section (signature: args)",
        "no Returns (or Yields) section",
    ),
    "clustersync.cli.commands.cmd_reproduce": (
        "no Parameters section (signature: args)",
        "no Returns (or Yields) section",
    ),
    "clustersync.cli.commands.cmd_run": (
        "no Parameters section (signature: args)",
        "no Returns (or Yields) section",
    ),
    "clustersync.cli.commands.cmd_scenarios": (
        "no Parameters section (signature: args)",
        "no Returns (or Yields) section",
    ),
    "clustersync.cli.commands.cmd_sweep": (
        "no Parameters section (signature: args)",
        "no Returns (or Yields) section",
    ),
    "clustersync.controllers.empty_diagnostics": (
        "no Parameters section (signature: batch, n)",
        "no Returns (or Yields) section",
    ),
    "clustersync.controllers.state_size": (
        "no Parameters section (signature: n)",
        "no Returns (or Yields) section",
    ),
    "clustersync.gains.Gains.cluster_gains": (
        "no Parameters section (signature: n)",
        "no Returns (or Yields) section",
    ),
    "clustersync.gains.Gains.heading_gains": (
        "no Parameters section (signature: n)",
        "no Returns (or Yields) section",
    ),
    "clustersync.gains.Gains.omega_bar": (
        "no Returns (or Yields) section",
    ),
    "clustersync.gains.Gains.sync_matrix": (
        "no Parameters section (signature: n)",
        "no Returns (or Yields) section",
    ),
    "clustersync.gains.Gains.uncoupled": (
        "no Returns (or Yields) section",
    ),
    "clustersync.gains.check_robot_count": (
        "no Parameters section (signature: n)",
        "no Returns (or Yields) section",
    ),
    "clustersync.cli.bag.cmd_analyze": (
        "no Parameters section (signature: args)",
        "no Returns (or Yields) section",
    ),
    "clustersync.hardware.bridge.Bridge.begin": (
        "no Parameters section (signature: timeout)",
    ),
    "clustersync.hardware.bridge.Bridge.request_stop": (
        "no Parameters section (signature: reason)",
    ),
    "clustersync.hardware.bridge.Bridge.shutdown": (
        "no Parameters section (signature: repeats, spacing)",
    ),
    "clustersync.hardware.bridge.Bridge.stats": (
        "no Returns (or Yields) section",
    ),
    "clustersync.hardware.bridge.BridgeStats.summary": (
        "no Returns (or Yields) section",
    ),
    "clustersync.cli.bridge.cmd_bridge": (
        "no Parameters section (signature: args)",
        "no Returns (or Yields) section",
    ),
    "clustersync.cli.bridge.cmd_virtual": (
        "no Parameters section (signature: args)",
        "no Returns (or Yields) section",
    ),
    "clustersync.hardware.dds.dds_topic": (
        "no Parameters section (signature: ros_name)",
        "no Returns (or Yields) section",
    ),
    "clustersync.hardware.dds.loopback_config": (
        "no Parameters section (signature: max_participants)",
    ),
    "clustersync.hardware.messages.Bool": (
        "documents fields [], the class has ['data']",
    ),
    "clustersync.hardware.messages.Header": (
        "documents fields [], the class has ['stamp', 'frame_id']",
    ),
    "clustersync.hardware.messages.Odometry": (
        "documents fields [], the class has ['header', 'child_frame_id', 'pose', 'twist']",
    ),
    "clustersync.hardware.messages.Point": (
        "documents fields [], the class has ['x', 'y', 'z']",
    ),
    "clustersync.hardware.messages.Pose": (
        "documents fields [], the class has ['position', 'orientation']",
    ),
    "clustersync.hardware.messages.PoseStamped": (
        "documents fields [], the class has ['header', 'pose']",
    ),
    "clustersync.hardware.messages.PoseWithCovariance": (
        "documents fields [], the class has ['pose', 'covariance']",
    ),
    "clustersync.hardware.messages.Quaternion": (
        "documents fields [], the class has ['x', 'y', 'z', 'w']",
    ),
    "clustersync.hardware.messages.Time": (
        "documents fields [], the class has ['sec', 'nanosec']",
    ),
    "clustersync.hardware.messages.Twist": (
        "documents fields [], the class has ['linear', 'angular']",
    ),
    "clustersync.hardware.messages.TwistStamped": (
        "documents fields [], the class has ['header', 'twist']",
    ),
    "clustersync.hardware.messages.TwistWithCovariance": (
        "documents fields [], the class has ['twist', 'covariance']",
    ),
    "clustersync.hardware.messages.Vector3": (
        "documents fields [], the class has ['x', 'y', 'z']",
    ),
    "clustersync.hardware.messages.stamp_ns": (
        "no Parameters section (signature: t)",
        "no Returns (or Yields) section",
    ),
    "clustersync.hardware.messages.twist": (
        "no Parameters section (signature: v, omega)",
        "no Returns (or Yields) section",
    ),
    "clustersync.hardware.messages.twist_stamped": (
        "no Parameters section (signature: v, omega, t_ns, frame_id)",
        "no Returns (or Yields) section",
    ),
    "clustersync.hardware.virtual.VirtualRobots": (
        ("Parameters lists ['scenario', 'robots', 'publish', 'holds', 'nans', 'teleports', "
         "'offsets', 'interface', 'peers', 'dds_config', 'participant', 'echo', "
         "'command_timeout'], signature has ['scenario', 'robots', 'publish', 'holds', 'nans', "
         "'teleports', 'offsets', 'interface', 'peers', 'participant', 'echo', 'dds_config', "
         "'command_timeout']"),
    ),
    "clustersync.hardware.virtual.VirtualRobots.advance": (
        "no Parameters section (signature: k)",
    ),
    "clustersync.hardware.virtual.VirtualRobots.control_time": (
        "no Parameters section (signature: k)",
        "no Returns (or Yields) section",
    ),
    "clustersync.hardware.virtual.VirtualRobots.run": (
        "no Parameters section (signature: duration)",
    ),
    "clustersync.hardware.virtual.VirtualRobots.sample": (
        "no Parameters section (signature: k, wall_ns)",
    ),
    "clustersync.hardware.virtual.VirtualRobots.step": (
        "no Parameters section (signature: k, wall_ns)",
    ),
    "clustersync.hardware.virtual.VirtualRobots.summary": (
        "no Returns (or Yields) section",
    ),
    "clustersync.conditioning.ConditioningReport.reasons": (
        "no Returns (or Yields) section",
    ),
    "clustersync.kinematics.as_cluster_positions": (
        "no Parameters section (signature: value, name, m)",
        "no Returns (or Yields) section",
    ),
    "clustersync.kinematics.position_part": (
        "no Parameters section (signature: c)",
        "no Returns (or Yields) section",
    ),
    "clustersync.physics.world.PhysicsWorld.displace": (
        "no Parameters section (signature: i, dx, dy, dq)",
    ),
    "clustersync.physics.world.PhysicsWorld.hold": (
        "no Parameters section (signature: i, qpos_free)",
    ),
    "clustersync.physics.world.PhysicsWorld.poses": (
        "no Parameters section (signature: qpos)",
        "no Returns (or Yields) section",
    ),
    "clustersync.physics.world.PhysicsWorld.set_targets": (
        "no Parameters section (signature: targets)",
    ),
    "clustersync.physics.world.PhysicsWorld.step": (
        "no Parameters section (signature: nstep)",
    ),
    "clustersync.physics.world.PhysicsWorld.tilt": (
        "no Returns (or Yields) section",
    ),
    "clustersync.physics.world.PhysicsWorld.wheel_speeds": (
        "no Returns (or Yields) section",
    ),
    "clustersync.report.Case": (
        "documents fields [], the class has ['scenario', 'mode', 'coupling', 'spec']",
    ),
    "clustersync.report.Doc.fig": (
        "no Parameters section (signature: path, caption)",
    ),
    "clustersync.report.Doc.h": (
        "no Parameters section (signature: level, text)",
    ),
    "clustersync.report.Doc.html": (
        "no Parameters section (signature: title)",
        "no Returns (or Yields) section",
    ),
    "clustersync.report.Doc.markdown": (
        "no Returns (or Yields) section",
    ),
    "clustersync.report.Doc.p": (
        "no Parameters section (signature: text)",
    ),
    "clustersync.report.Doc.table": (
        "no Parameters section (signature: header, rows)",
    ),
    "clustersync.report.Doc.ul": (
        "no Parameters section (signature: items)",
    ),
    "clustersync.report.lateral_error": (
        "no Parameters section (signature: result, run)",
        "no Returns (or Yields) section",
    ),
    "clustersync.report.lemma2_candidate_rises": (
        "no Parameters section (signature: result, run)",
        "no Returns (or Yields) section",
    ),
    "clustersync.robots.saturate_kernel": (
        "no Parameters section (signature: v, w, v_max, w_max, wheel_max, r_w, b, mode)",
        "no Returns (or Yields) section",
    ),
    "clustersync.robots.unicycle_arc": (
        "no Parameters section (signature: x, y, q, v, w, dt)",
        "no Returns (or Yields) section",
    ),
    "clustersync.robots.wheel_from_body": (
        "no Parameters section (signature: v, w, r_w, b)",
        "no Returns (or Yields) section",
    ),
    "clustersync.stability.GainCertificate.condition": (
        "no Parameters section (signature: name)",
        "no Returns (or Yields) section",
    ),
    "clustersync.stability.GainCertificate.summary": (
        "no Returns (or Yields) section",
    ),
    "clustersync.stability.GainCertificate.to_dict": (
        "no Returns (or Yields) section",
    ),
    "clustersync.stability.Interval.as_tuple": (
        "no Returns (or Yields) section",
    ),
    "clustersync.stability.q3_matrix": (
        "no Returns (or Yields) section",
    ),
    "clustersync.sweep.chunk_runs": (
        "no Parameters section (signature: spec, chunk)",
        "no Returns (or Yields) section",
    ),
    "clustersync.trajectories.ClusterTrajectory.pair": (
        "no Parameters section (signature: x_c, y_c, theta_c, d)",
        "no Returns (or Yields) section",
    ),
    "clustersync.trajectories.ClusterTrajectory.triangle": (
        "no Parameters section (signature: x_c, y_c, theta_c, p, q, beta_c)",
        "no Returns (or Yields) section",
    ),
    "clustersync.trajectories.FeasibilityReport.summary": (
        "no Returns (or Yields) section",
    ),
    "clustersync.trajectories.Signal.bounds": (
        "no Returns (or Yields) section",
    ),
    "clustersync.trajectories.Signal.coefficients": (
        "no Parameters section (signature: n_terms)",
        "no Returns (or Yields) section",
    ),
    "clustersync.trajectories.circle_pair": (
        ("Parameters lists ['radius', 'period', 'center', 'theta_c', 'phase', 'd'], signature "
         "has ['radius', 'period', 'center', 'theta_c', 'd', 'phase']"),
    ),
    "clustersync.trajectories.constant": (
        "no Parameters section (signature: value)",
        "no Returns (or Yields) section",
    ),
    "clustersync.trajectories.cosine": (
        "no Parameters section (signature: amplitude, period, phase)",
        "no Returns (or Yields) section",
    ),
    "clustersync.trajectories.ramp": (
        "no Parameters section (signature: rate, start)",
        "no Returns (or Yields) section",
    ),
    "clustersync.trajectories.rotating_formation": (
        ("Parameters lists ['radius', 'period', 'center', 'phase', 'period_rot', 'theta0', 'p', "
         "'q', 'beta_c'], signature has ['radius', 'period', 'period_rot', 'theta0', 'center', "
         "'p', 'q', 'beta_c', 'phase']"),
    ),
    "clustersync.trajectories.sinusoid": (
        "no Parameters section (signature: amplitude, period, phase)",
        "no Returns (or Yields) section",
    ),
    "clustersync.trajectories.time_varying_shape": (
        ("Parameters lists ['radius', 'period', 'center', 'theta_c', 'p_mean', 'p_amplitude', "
         "'p_period', 'q', 'beta_c'], signature has ['radius', 'period', 'p_mean', "
         "'p_amplitude', 'p_period', 'q', 'beta_c', 'center', 'theta_c']"),
    ),
}


# ---------------------------------------------------------------------------------------
# parsing


@dataclasses.dataclass
class Doc:
    summary: str
    sections: dict[str, list[str]]
    defects: list[str]


def parse(doc: str | None) -> Doc:
    """Split a docstring into its summary and numpydoc sections (body lines per header)."""
    lines = inspect.cleandoc(doc or "").splitlines()
    summary = lines[0].strip() if lines else ""
    sections: dict[str, list[str]] = {}
    defects: list[str] = []
    current = None
    i = 0
    while i < len(lines):
        line = lines[i]
        nxt = lines[i + 1].strip() if i + 1 < len(lines) else ""
        if line.strip() and not line[0].isspace() and _DASHES.fullmatch(nxt):
            head = line.strip()
            if head not in SECTIONS:
                defects.append(f"unknown section {head!r}")
            elif len(nxt) != len(head):
                defects.append(f"{head}: underline of {len(nxt)} dashes under {len(head)} "
                               "characters")
            if head in sections:
                defects.append(f"{head}: section given twice")
            current = head
            sections[head] = []
            i += 2
            continue
        if (line.strip() and not line[0].isspace()
                and _UNDERLINED_LOOKALIKE.fullmatch(line.strip())):
            defects.append(f"{line.strip()!r} is not a section (no dashed underline)")
        if current is not None:
            sections[current].append(line)
        i += 1
    return Doc(summary, sections, defects)


def entries(doc: Doc, section: str) -> list[str]:
    """The names an entry list documents, in order (``a, b : int`` gives a and b)."""
    names = []
    for line in doc.sections.get(section, []):
        if not line.strip() or line[0].isspace():
            continue  # blank or description
        m = _ENTRY.fullmatch(line.rstrip())
        if m is None:
            doc.defects.append(f"{section}: malformed entry {line.strip()!r} "
                               "(expected 'name : type')")
            continue
        names += m["names"].split(", ")
    return names


# ---------------------------------------------------------------------------------------
# what is public, and what its docstring must say


def _unwrap(obj):
    return getattr(obj, "py_func", obj)  # numba dispatchers wrap the Python function


def public_objects(modname: str) -> list[tuple[str, object]]:
    """(qualified name, object) of the module's public functions and classes."""
    module = importlib.import_module(modname)
    exported = set(getattr(module, "__all__", ()))
    out = []
    for name in sorted(exported | set(vars(module))):
        if name not in exported and name.startswith("_"):
            continue
        obj = getattr(module, name)
        if not (inspect.isclass(obj) or inspect.isfunction(_unwrap(obj))):
            continue  # constants
        if name not in exported and getattr(obj, "__module__", None) != modname:
            continue  # imported from elsewhere: checked where it is defined
        if getattr(obj, "__module__", "").startswith("clustersync"):
            out.append((f"{obj.__module__}.{obj.__qualname__}", obj))
    return out


def _documented_params(func, doc: Doc, bound: bool) -> list[str]:
    sig = inspect.signature(func)
    params = list(sig.parameters.values())
    if bound:
        params = params[1:]  # self / cls
    return [("*" if p.kind is p.VAR_POSITIONAL else "**" if p.kind is p.VAR_KEYWORD else "")
            + p.name for p in params]


def _check_parameters(expected: list[str], doc: Doc, defects: list[str]) -> None:
    listed = entries(doc, "Parameters")
    if expected and "Parameters" not in doc.sections:
        defects.append(f"no Parameters section (signature: {', '.join(expected)})")
    elif listed != expected:
        defects.append(f"Parameters lists {listed}, signature has {expected}")


def _returns_a_value(func) -> bool:
    """Whether the function gives something back: a non-None return annotation, or (read
    from its source) a ``return value`` / ``yield`` of its own (nested functions aside)."""
    ann = inspect.signature(func).return_annotation
    if ann is not inspect.Signature.empty and ann is not None and ann != "None":
        return True
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(func)))
    except (OSError, TypeError, SyntaxError):
        return False
    (node,) = tree.body
    todo = list(node.body)
    while todo:
        n = todo.pop()
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda)):
            continue
        if isinstance(n, (ast.Yield, ast.YieldFrom)):
            return True
        if (isinstance(n, ast.Return) and n.value is not None
                and not (isinstance(n.value, ast.Constant) and n.value.value is None)):
            return True
        todo.extend(ast.iter_child_nodes(n))
    return False


def function_defects(func, bound: bool = False) -> list[str]:
    func = _unwrap(func)
    if not (func.__doc__ or "").strip():
        return ["no docstring"]
    doc = parse(func.__doc__)
    defects = doc.defects
    _check_parameters(_documented_params(func, doc, bound), doc, defects)
    if _returns_a_value(func) and not {"Returns", "Yields"} & set(doc.sections):
        defects.append("no Returns (or Yields) section")
    for section in ("Returns", "Yields", "Raises"):
        if section in doc.sections and not any(x.strip() for x in doc.sections[section]):
            defects.append(f"{section}: empty section")
    return defects


def _own_fields(cls) -> list[str]:
    """The fields a dataclass or named tuple adds to those of its bases (documented there)."""
    if dataclasses.is_dataclass(cls):
        inherited = {f.name for base in cls.__mro__[1:] if dataclasses.is_dataclass(base)
                     for f in dataclasses.fields(base)}
        return [f.name for f in dataclasses.fields(cls) if f.name not in inherited]
    return list(cls._fields)


def class_defects(cls) -> list[str]:
    if not (cls.__doc__ or "").strip():
        return ["no docstring"]
    doc = parse(cls.__doc__)
    defects = doc.defects
    if dataclasses.is_dataclass(cls) or hasattr(cls, "_fields"):
        fields = _own_fields(cls)
        listed = entries(doc, "Parameters") + entries(doc, "Attributes")
        if listed != fields:
            defects.append(f"documents fields {listed}, the class has {fields}")
    elif "__init__" in vars(cls) and inspect.isfunction(vars(cls)["__init__"]):
        init = vars(cls)["__init__"]
        expected = _documented_params(init, doc, bound=True)
        init_doc = parse(init.__doc__) if (init.__doc__ or "").strip() else None
        if init_doc is not None and "Parameters" in init_doc.sections:
            doc, defects = init_doc, defects + init_doc.defects
        _check_parameters(expected, doc, defects)
    return defects


def method_defects(cls) -> dict[str, list[str]]:
    out = {}
    for name, attr in vars(cls).items():
        if name.startswith("_"):
            continue
        qual = f"{cls.__module__}.{cls.__qualname__}.{name}"
        if isinstance(attr, property):
            if not (attr.__doc__ or "").strip():
                out[qual] = ["no docstring"]
            continue
        if isinstance(attr, staticmethod):
            out[qual] = function_defects(attr.__func__)
        elif isinstance(attr, classmethod):
            out[qual] = function_defects(attr.__func__, bound=True)
        elif inspect.isfunction(attr):
            out[qual] = function_defects(attr, bound=True)
    return out


def module_defects(modname: str) -> dict[str, list[str]]:
    """Every defect of the module's public API, by qualified name (empty lists included)."""
    module = importlib.import_module(modname)
    out = {modname: [] if (module.__doc__ or "").strip() else ["no module docstring"]}
    for qual, obj in public_objects(modname):
        if inspect.isclass(obj):
            out[qual] = class_defects(obj)
            out |= method_defects(obj)
        else:
            out[qual] = function_defects(obj)
    return out


# ---------------------------------------------------------------------------------------
# the parser itself


def test_parser_reads_sections_and_entries():
    def documented(a, b, *args, c=1, **kw):
        """Summary.

        Parameters
        ----------
        a, b : int
            Two numbers.
        *args : float
        c
            Untyped.
        **kw : dict

        Returns
        -------
        int
        """

    doc = parse(documented.__doc__)
    assert doc.summary == "Summary."
    assert list(doc.sections) == ["Parameters", "Returns"]
    assert entries(doc, "Parameters") == ["a", "b", "*args", "c", "**kw"]
    assert doc.defects == []
    assert function_defects(documented) == []


def test_parser_finds_every_kind_of_defect():
    def f(x, y, *, z=0):
        """Summary.

        Parameters
        ----------
        y : float
        x: float
            Missing space before the colon.
        Paramters
        ---------
        Returns:
            Not a section.
        """
        return x + y + z

    assert function_defects(f) == [
        "unknown section 'Paramters'",
        "'Returns:' is not a section (no dashed underline)",
        "Parameters: malformed entry 'x: float' (expected 'name : type')",
        "Parameters lists ['y'], signature has ['x', 'y', 'z']",
        "no Returns (or Yields) section",
    ]

    def g(a) -> None:
        """Summary.

        Parameters
        --------
        a : int
        """

    assert function_defects(g) == ["Parameters: underline of 8 dashes under 10 characters"]

    def h(a) -> None:
        """The parameter is mentioned (a) but there is no section."""

    assert function_defects(h) == ["no Parameters section (signature: a)"]
    assert function_defects(lambda: 1) == ["no docstring"]


def test_parser_checks_class_fields_and_constructors():
    @dataclasses.dataclass
    class D:
        """A dataclass.

        Attributes
        ----------
        b : int
        a : int
        """

        a: int
        b: int

    assert class_defects(D) == ["documents fields ['b', 'a'], the class has ['a', 'b']"]

    class C:
        """A class.

        Parameters
        ----------
        x : float
        """

        def __init__(self, x, y):
            pass

        def method(self, k):
            """No section."""
            return k

        def nothing(self):
            """Returns nothing: no section needed."""
            if self:
                return None

            def inner():
                return 1  # a nested function's return is not this method's

            print(inner)

    assert class_defects(C) == ["Parameters lists ['x'], signature has ['x', 'y']"]
    assert method_defects(C) == {
        f"{__name__}.{C.__qualname__}.method": ["no Parameters section (signature: k)",
                                                "no Returns (or Yields) section"],
        f"{__name__}.{C.__qualname__}.nothing": []}


# ---------------------------------------------------------------------------------------
# the package


def test_every_public_module_is_checked():
    assert {"clustersync.hardware", "clustersync.hardware.bridge", "clustersync.hardware.bag",
            "clustersync.sweep", "clustersync.scenario"} <= set(ALL_MODULES)
    assert not any("._" in m for m in ALL_MODULES)
    # names re-exported from a private module are still checked, where they are defined
    quals = {q for m in ALL_MODULES for q, _ in public_objects(m)}
    for name in clustersync.__all__:
        obj = getattr(clustersync, name)
        if inspect.isclass(obj) or inspect.isfunction(_unwrap(obj)):
            assert f"{obj.__module__}.{obj.__qualname__}" in quals, name


@pytest.mark.parametrize("modname", ALL_MODULES)
def test_public_api_docstrings_are_numpydoc_and_match_the_signatures(modname):
    found = module_defects(modname)
    new = {q: [d for d in ds if d not in KNOWN_DOCSTRING_DEFECTS.get(q, ())]
           for q, ds in found.items()}
    new = {q: ds for q, ds in new.items() if ds}
    assert not new, "docstring defects:\n" + "\n".join(
        f"  {q}: {d}" for q, ds in new.items() for d in ds)
    fixed = [(q, d) for q, ds in KNOWN_DOCSTRING_DEFECTS.items() if q in found
             for d in ds if d not in found[q]]
    assert not fixed, f"fixed, delete from KNOWN_DOCSTRING_DEFECTS: {fixed}"


def test_the_allow_list_names_only_existing_public_objects():
    every = {q for m in ALL_MODULES for q in module_defects(m)}
    assert not set(KNOWN_DOCSTRING_DEFECTS) - every


def _signatures(modname: str):
    """(qualified name, signature) of every public function, method and constructor."""
    for qual, obj in public_objects(modname):
        if not inspect.isclass(obj):
            yield qual, inspect.signature(_unwrap(obj))
            continue
        if obj.__init__ is not object.__init__ or obj.__new__ is not object.__new__:
            with contextlib.suppress(ValueError, TypeError):  # no introspectable signature
                yield qual, inspect.signature(obj)
        for name, attr in vars(obj).items():
            func = getattr(attr, "__func__", attr)
            if not name.startswith("_") and inspect.isfunction(func):
                yield f"{qual}.{name}", inspect.signature(func)


# Public callables that take **kwargs to forward them, each with a call that must reject a
# misspelled option (none today: the plant registry of clustersync.sim replaced the one).
FORWARDS_KEYWORDS: dict = {}


def test_no_public_callable_swallows_unknown_keywords():
    """A misspelled option must be a TypeError naming it, not silently ignored: no public
    function, method or constructor takes ``**kwargs`` except the listed forwarders."""
    swallowing = sorted({q for m in ALL_MODULES for q, sig in _signatures(m)
                         if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())})
    assert swallowing == sorted(FORWARDS_KEYWORDS), f"take **kwargs: {swallowing}"



@pytest.mark.parametrize("modname", MODULES)
def test_docstring_examples_run(modname):
    module = importlib.import_module(f"clustersync.{modname}")
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
