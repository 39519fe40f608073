"""rosbag2 (MCAP) logs of bridge runs and simulation exports, and reading them back.

The package, by concept:

``schema``
    What a bag holds: topics, message types, the internals and cluster layouts
    (:func:`diagnostics_layout`), the rosbags typestore and the serialized templates the
    fast CDR encoders patch. Its docstring is the format's reference.
``writer``
    The crash-safe growing MCAP file and metadata.yaml (rosbag2 directory layout).
``logger``
    :class:`BagLogger` (a bridge run, live) and :func:`export_bag` (a simulated run).
``reader``
    :func:`read_bag` and :class:`BagResult`.
``recovery``
    :func:`repair_bag` (also named :func:`recover_bag`): a bag whose writer was killed gets
    its torn end cut and its MCAP summary and index rebuilt; :func:`has_summary`.
``replay``
    :func:`replay_metrics`: metrics of recorded steps with the simulator's kernels.

Imports: the modules here may import the core (controllers, kinematics, metrics, angles,
errors, _jit), the scenario, the engine, batch/results, io and ``hardware.dds`` (topic
names); never the CLI (``clustersync.cli.bag`` imports this package, not the reverse).
"""

from __future__ import annotations

from .logger import BagLogger, export_bag
from .reader import BagResult, read_bag
from .recovery import has_summary, recover_bag, repair_bag
from .replay import replay_metrics
from .schema import (
    BAG_VERSION,
    CLUSTER_TOPIC,
    EVENTS_TOPIC,
    GROUND_TRUTH_TOPIC,
    INTERNALS_TOPIC,
    LAYOUT_VERSION,
    SCENARIO_TOPIC,
    T_ARRAY,
    T_POSE,
    T_STRING,
    T_TWIST,
    T_TWIST_STAMPED,
    BagError,
    diagnostics_layout,
)

__all__ = [
    "BAG_VERSION",
    "CLUSTER_TOPIC",
    "EVENTS_TOPIC",
    "GROUND_TRUTH_TOPIC",
    "INTERNALS_TOPIC",
    "LAYOUT_VERSION",
    "SCENARIO_TOPIC",
    "T_ARRAY",
    "T_POSE",
    "T_STRING",
    "T_TWIST",
    "T_TWIST_STAMPED",
    "BagError",
    "BagLogger",
    "BagResult",
    "diagnostics_layout",
    "export_bag",
    "has_summary",
    "read_bag",
    "recover_bag",
    "repair_bag",
    "replay_metrics",
]
