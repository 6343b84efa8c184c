"""Your own scan: from a file in a scanner's format to a scene, an image or a turntable.

* :mod:`rcq.scan.presets`: transfer-function presets (CT in Hounsfield
  units, MR, data-relative percentiles) and JSON preset files;
* :mod:`rcq.scan.views`: named anatomical views and the camera framing;
* :mod:`rcq.scan.scene`: the Mitsuba scene around a scan (XML and data);
* :mod:`rcq.scan.check`: warnings when a TF cannot show the data;
* :mod:`rcq.scan.render`: :func:`prepare`, :func:`render_scan`,
  :func:`render_orbit`.

Reading the files is :mod:`rcq.io.readers` (a lower layer).
"""

from rcq.scan.render import prepare, render_orbit, render_scan, write

__all__ = ["prepare", "render_orbit", "render_scan", "write"]
