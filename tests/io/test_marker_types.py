"""The MarkerArray definitions kept as data are rosbags' own (ROS 1 Noetic, ROS 2 Jazzy stores)."""
from __future__ import annotations

import pytest
from rosbags.typesys import Stores, get_typestore

from iscr_fusion.io.marker_types import fielddefs
from iscr_fusion.io.markers import MARKER_TYPES


@pytest.mark.parametrize("ros1, store", [(True, Stores.ROS1_NOETIC), (False, Stores.ROS2_JAZZY)])
def test_the_kept_definitions_are_the_stores_own(ros1, store):
    src = get_typestore(store)
    kept = fielddefs(ros1)
    assert set(kept) == {n for n in MARKER_TYPES if n in src.fielddefs}
    for name, defs in kept.items():
        assert repr(defs) == repr(src.fielddefs[name]), name  # node types as rosbags' enum, not ints
