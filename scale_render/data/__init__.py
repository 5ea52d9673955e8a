"""Training data on disk: the packed SCALE format (``packed.py``), the preparation of a user's
own scans into it (``prepare.py``) and its contact sheet (``show.py``)."""
