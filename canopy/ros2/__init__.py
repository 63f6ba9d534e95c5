"""The stack's ROS 2 view without ROS 2: messages (:mod:`.messages`: type descriptions,
RIHS01 hashes, CDR) and rmw_zenoh's mapping onto Zenoh (:mod:`.rmw_zenoh`: keys, liveliness
tokens, attachments). The process that publishes the view is :mod:`canopy.ros2_bridge`.
"""
