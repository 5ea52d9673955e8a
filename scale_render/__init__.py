"""scale-render: body motions to rendered clothed humans (SCALE + SMPLpix), CPU-friendly."""

__version__ = "0.1.0"
