"""The MarkerArray types of rosbags' ROS 1 Noetic and ROS 2 Jazzy type stores, as plain data.

Generated from rosbags' own stores (``tests/io/test_marker_types.py`` regenerates them and fails
when they differ), so that writing an estimate bag's markers registers the standard definitions
(standard md5sums and schemas) without importing a whole type store at start-up.  Node types are
stored as the integers of ``rosbags.interfaces.Nodetype``.
"""

from __future__ import annotations

from typing import Any

FIELDDEFS: dict[str, dict[str, Any]] = {'ros1': {'builtin_interfaces/msg/Duration': ([],
                                              [('sec', (1, ('int32', 0))), ('nanosec', (1, ('uint32', 0)))]),
          'sensor_msgs/msg/CompressedImage': ([],
                                              [('header', (2, 'std_msgs/msg/Header')),
                                               ('format', (1, ('string', 0))),
                                               ('data', (4, ((1, ('uint8', 0)), 0)))]),
          'std_msgs/msg/ColorRGBA': ([],
                                     [('r', (1, ('float32', 0))),
                                      ('g', (1, ('float32', 0))),
                                      ('b', (1, ('float32', 0))),
                                      ('a', (1, ('float32', 0)))]),
          'visualization_msgs/msg/Marker': ([('ARROW', 'uint8', 0),
                                             ('CUBE', 'uint8', 1),
                                             ('SPHERE', 'uint8', 2),
                                             ('CYLINDER', 'uint8', 3),
                                             ('LINE_STRIP', 'uint8', 4),
                                             ('LINE_LIST', 'uint8', 5),
                                             ('CUBE_LIST', 'uint8', 6),
                                             ('SPHERE_LIST', 'uint8', 7),
                                             ('POINTS', 'uint8', 8),
                                             ('TEXT_VIEW_FACING', 'uint8', 9),
                                             ('MESH_RESOURCE', 'uint8', 10),
                                             ('TRIANGLE_LIST', 'uint8', 11),
                                             ('ADD', 'uint8', 0),
                                             ('MODIFY', 'uint8', 0),
                                             ('DELETE', 'uint8', 2),
                                             ('DELETEALL', 'uint8', 3)],
                                            [('header', (2, 'std_msgs/msg/Header')),
                                             ('ns', (1, ('string', 0))),
                                             ('id', (1, ('int32', 0))),
                                             ('type', (1, ('int32', 0))),
                                             ('action', (1, ('int32', 0))),
                                             ('pose', (2, 'geometry_msgs/msg/Pose')),
                                             ('scale', (2, 'geometry_msgs/msg/Vector3')),
                                             ('color', (2, 'std_msgs/msg/ColorRGBA')),
                                             ('lifetime', (2, 'builtin_interfaces/msg/Duration')),
                                             ('frame_locked', (1, ('bool', 0))),
                                             ('points', (4, ((2, 'geometry_msgs/msg/Point'), 0))),
                                             ('colors', (4, ((2, 'std_msgs/msg/ColorRGBA'), 0))),
                                             ('text', (1, ('string', 0))),
                                             ('mesh_resource', (1, ('string', 0))),
                                             ('mesh_use_embedded_materials', (1, ('bool', 0)))]),
          'visualization_msgs/msg/MarkerArray': ([],
                                                 [('markers',
                                                   (4, ((2, 'visualization_msgs/msg/Marker'), 0)))])},
 'ros2': {'builtin_interfaces/msg/Duration': ([],
                                              [('sec', (1, ('int32', 0))), ('nanosec', (1, ('uint32', 0)))]),
          'sensor_msgs/msg/CompressedImage': ([],
                                              [('header', (2, 'std_msgs/msg/Header')),
                                               ('format', (1, ('string', 0))),
                                               ('data', (4, ((1, ('uint8', 0)), 0)))]),
          'std_msgs/msg/ColorRGBA': ([],
                                     [('r', (1, ('float32', 0))),
                                      ('g', (1, ('float32', 0))),
                                      ('b', (1, ('float32', 0))),
                                      ('a', (1, ('float32', 0)))]),
          'visualization_msgs/msg/Marker': ([('ARROW', 'int32', 0),
                                             ('CUBE', 'int32', 1),
                                             ('SPHERE', 'int32', 2),
                                             ('CYLINDER', 'int32', 3),
                                             ('LINE_STRIP', 'int32', 4),
                                             ('LINE_LIST', 'int32', 5),
                                             ('CUBE_LIST', 'int32', 6),
                                             ('SPHERE_LIST', 'int32', 7),
                                             ('POINTS', 'int32', 8),
                                             ('TEXT_VIEW_FACING', 'int32', 9),
                                             ('MESH_RESOURCE', 'int32', 10),
                                             ('TRIANGLE_LIST', 'int32', 11),
                                             ('ARROW_STRIP', 'int32', 12),
                                             ('ADD', 'int32', 0),
                                             ('MODIFY', 'int32', 0),
                                             ('DELETE', 'int32', 2),
                                             ('DELETEALL', 'int32', 3)],
                                            [('header', (2, 'std_msgs/msg/Header')),
                                             ('ns', (1, ('string', 0))),
                                             ('id', (1, ('int32', 0))),
                                             ('type', (1, ('int32', 0))),
                                             ('action', (1, ('int32', 0))),
                                             ('pose', (2, 'geometry_msgs/msg/Pose')),
                                             ('scale', (2, 'geometry_msgs/msg/Vector3')),
                                             ('color', (2, 'std_msgs/msg/ColorRGBA')),
                                             ('lifetime', (2, 'builtin_interfaces/msg/Duration')),
                                             ('frame_locked', (1, ('bool', 0))),
                                             ('points', (4, ((2, 'geometry_msgs/msg/Point'), 0))),
                                             ('colors', (4, ((2, 'std_msgs/msg/ColorRGBA'), 0))),
                                             ('texture_resource', (1, ('string', 0))),
                                             ('texture', (2, 'sensor_msgs/msg/CompressedImage')),
                                             ('uv_coordinates',
                                              (4, ((2, 'visualization_msgs/msg/UVCoordinate'), 0))),
                                             ('text', (1, ('string', 0))),
                                             ('mesh_resource', (1, ('string', 0))),
                                             ('mesh_file', (2, 'visualization_msgs/msg/MeshFile')),
                                             ('mesh_use_embedded_materials', (1, ('bool', 0)))]),
          'visualization_msgs/msg/MarkerArray': ([],
                                                 [('markers',
                                                   (4, ((2, 'visualization_msgs/msg/Marker'), 0)))]),
          'visualization_msgs/msg/MeshFile': ([],
                                              [('filename', (1, ('string', 0))),
                                               ('data', (4, ((1, ('uint8', 0)), 0)))]),
          'visualization_msgs/msg/UVCoordinate': ([],
                                                  [('u', (1, ('float32', 0))), ('v', (1, ('float32', 0)))])}}
"""``ros1`` / ``ros2`` -> type name -> rosbags field definitions (node types as integers)."""


def fielddefs(ros1: bool) -> dict[str, Any]:
    """The field definitions of the MarkerArray types for a ROS 1 or a ROS 2 type store."""
    from rosbags.interfaces import Nodetype

    def typed(x: Any, in_field: bool = False) -> Any:
        if isinstance(x, list):
            return [typed(i) for i in x]
        if isinstance(x, tuple):
            if len(x) == 2 and isinstance(x[0], int) and not isinstance(x[0], bool) and in_field:
                return (Nodetype(x[0]), typed(x[1], True))
            return tuple(typed(i, True) for i in x)
        return x

    return {name: typed(defs) for name, defs in FIELDDEFS["ros1" if ros1 else "ros2"].items()}
