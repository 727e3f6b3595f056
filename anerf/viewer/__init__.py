"""The interactive viewer behind ``anerf view PATH`` (a browser page served by viser).

Three kinds of path, told apart by :func:`~anerf.viewer.sources.open_source`:

* a **fitted scene** (a run folder of ``anerf fit``): rendered from the camera the user drags in
  the browser -- a low-resolution preview while the camera moves, refined when it stops;
* a **generator run** (a run folder of ``anerf train``): rendered from the browser camera, with
  buttons and seeds for new shape and appearance codes (separate parts of the latent code);
* a **dataset** (anything ``anerf view-poses`` reads): its cameras as frustums with their images.

:mod:`anerf.viewer.sources` loads and renders (torch only, no viser);
:mod:`anerf.viewer.app` serves them (imports viser, an optional dependency: ``pip install
'anerf[viewer]'``); :mod:`anerf.viewer.client` speaks the page's websocket protocol without a browser
(tests, ``bench/bench_viewer.py``). Nothing else in anerf imports viser.
"""

from anerf.viewer.sources import (
    DatasetSource,
    FittedSceneSource,
    GeneratorSource,
    ViewCamera,
    ViewerError,
    open_source,
)

__all__ = ["open_source", "ViewerError", "ViewCamera", "DatasetSource", "FittedSceneSource", "GeneratorSource"]
