"""Synthetic training data: the built-in outfits (``outfits.py``, one class each), the garments
they are cut from (``garments.py``), the cloth simulation of their loose parts (``cloth.py``) and
the writer of a packed dataset from motions (``dataset.py``, ``scale-render synth``)."""
