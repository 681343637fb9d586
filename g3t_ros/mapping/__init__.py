"""The mapper side (ROS-free): the streaming mapper that consumes ChunkPredictions
(``g3t_ros.mapping.mapper.Mapper``): chunk store, alignment, the GTSAM pose graph, map assembly
and persistence."""
