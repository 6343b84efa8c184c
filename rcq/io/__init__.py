"""Files in and out: images (EXR, PNG), Mitsuba ``.vol`` grids, scenes."""

from rcq.io.images import atomic_path, read_exr, srgb8, write_exr, write_png

__all__ = ["atomic_path", "read_exr", "srgb8", "write_exr", "write_png"]
