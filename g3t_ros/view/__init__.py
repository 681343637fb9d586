"""``g3t view``: the map in 3-D in a web browser (viser), from a run folder (``run_folder``) or
live from the mapper's topics (``live``); the scene and its layers (``scene``), the map's
decimation and tiles (``tiles``), the web server (``server``)."""
