"""vismem: robot motion control from a visual memory (Remazeilles, Chaumette, Gros, ICRA 2004)."""

__version__ = "0.1.0"

# OpenCV reads its decoder's size limit when it is first imported (any vismem module may be
# the first); vismem.imageio.MAX_IMAGE_PIXELS is the limit vismem checks itself, with its own
# message, and this keeps OpenCV's backstop at the same figure
__import__("os").environ.setdefault("CV_IO_MAX_IMAGE_PIXELS", str(64_000_000))
