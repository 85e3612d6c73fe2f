"""Our own run of Google's BlazePose networks (Apache-2.0 tflite files, pinned by hash in
``models.py``): a small tflite reader (``tflite.py``), a torch executor of the graph
(``network.py``), and mediapipe's pose graph written in numpy (``graph.py``, ``filters.py``,
``solution.py``), so detection runs on any Python Blender ships, batched, on a GPU where torch
has one, with mediapipe itself only a test oracle."""
