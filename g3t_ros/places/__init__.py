"""Places: what a cross-robot (or cross-session) place match needs of one keyframe, and the match.

* ``place``: a keyframe's ORB keypoints with valid 3-D positions in its chunk's gravity frame, their
  descriptors and their binary words (``Place``, sampled from a chunk's pointmap by ``place_of``);
* ``words``: the retrieval words of a descriptor, a fixed bit-sampling LSH (no trained vocabulary);
* ``database``: an inverted index of the words with tf-idf cosine retrieval (``PlaceDatabase``);
* ``verify``: a candidate verified by a gravity-aware RANSAC of Sim_y(3) on 2-point minimal sets,
  refit with GA-Procrustes (``verify_places``).

No ROS here: the inference side makes places, the mapper side matches them (``g3t_ros.mapping.fleet``).
"""
