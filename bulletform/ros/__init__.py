"""Episodes as rosbag2 folders (MCAP storage) without a ROS install: the bag format
(:mod:`~bulletform.ros.mcap_file`, :mod:`~bulletform.ros.bag`) and the ROS 2 messages of a step
(:mod:`~bulletform.ros.messages`). The recording wrapper is
:class:`bulletform.wrappers.RecordRosbag`; docs/recording.md is the user's manual."""
