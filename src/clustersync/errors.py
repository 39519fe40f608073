"""Exceptions raised by clustersync for bad input.

Every message names the offending argument, what was expected (shape or range) and the
value received, so a user can fix the call without reading a traceback.
"""

from __future__ import annotations


class ClusterSyncError(ValueError):
    """Base class of every input error clustersync raises (a ``ValueError``)."""


class ShapeError(ClusterSyncError):
    """An array argument has the wrong shape."""


class RangeError(ClusterSyncError):
    """A value is non-finite or outside its allowed range."""


class SingularFormationError(ClusterSyncError):
    """A formation is at (or numerically at) a cluster-space singularity (spec §2.6)."""


class ChiralityError(ClusterSyncError):
    """A clockwise formation was given while the unsigned shape angle β was requested."""
