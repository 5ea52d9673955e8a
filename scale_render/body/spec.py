"""Which body a dataset or a run was made with, recorded so that loading it rebuilds that body.

A :class:`BodySpec` is plain data (``body`` in a dataset's ``meta.json``, ``body.json`` in a run
folder): the kind, Anny's phenotype, or the SMPL model file by path and SHA-256 (the file is the
user's and never copied). Records made before bodies were recorded mean the neutral Anny.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from scale_render.errors import InputError

BODY_FILE = "body.json"
"""The body spec inside a run folder."""


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass
class BodySpec:
    """A body model by name and parameters.

    Attributes:
        kind: ``anny`` or ``smpl``. phenotype: Anny's complete phenotype (every label; empty:
            neutral). smpl_model: path of the SMPL file. smpl_sha256: its hash when recorded.
    """

    kind: str = "anny"
    phenotype: dict[str, float] = field(default_factory=dict)
    smpl_model: str = ""
    smpl_sha256: str = ""

    @classmethod
    def of(cls, body) -> "BodySpec":
        """The spec of a loaded :class:`~scale_render.body.BodyModel`."""
        if body.name == "anny":
            return cls("anny", phenotype=dict(body.phenotype))
        return cls("smpl", smpl_model=body.model_path, smpl_sha256=file_sha256(body.model_path))

    @classmethod
    def from_dict(cls, values: dict, source: str | Path) -> "BodySpec":
        """Parse a recorded spec, naming ``source`` and the field on a bad value."""
        if not isinstance(values, dict):
            raise InputError(source, f"body: expected an object, got {type(values).__name__}")
        unknown = set(values) - {"kind", "phenotype", "smpl_model", "smpl_sha256"}
        if unknown:
            raise InputError(source, f"body: unknown field(s) {', '.join(sorted(unknown))}")
        spec = cls(**values)
        if spec.kind not in ("anny", "smpl"):
            raise InputError(source, f"body.kind: expected anny or smpl, got '{spec.kind}'")
        return spec

    def to_dict(self) -> dict:
        return asdict(self)

    def neutral_phenotype(self) -> dict[str, float]:
        from scale_render.body.anny_body import parse_phenotype

        return parse_phenotype(self.phenotype)

    def same_body(self, other: "BodySpec") -> bool:
        """Whether both specs build the same body (a file is the same by hash where both know it)."""
        if self.kind != other.kind:
            return False
        if self.kind == "anny":
            return self.neutral_phenotype() == other.neutral_phenotype()
        if self.smpl_sha256 and other.smpl_sha256:
            return self.smpl_sha256 == other.smpl_sha256
        return Path(self.smpl_model).resolve() == Path(other.smpl_model).resolve()

    def describe(self) -> str:
        """One phrase: ``anny (neutral)``, ``anny (height 0.8)``, ``smpl (path)``."""
        if self.kind == "smpl":
            return f"smpl ({self.smpl_model})"
        changed = {k: v for k, v in self.neutral_phenotype().items() if v != 0.5}
        return "anny (" + (", ".join(f"{k} {v:g}" for k, v in changed.items()) or "neutral") + ")"

    def load(self, source: str | Path = "body"):
        """Build the body. An SMPL file that is missing or differs from the recorded hash is
        refused in one line naming ``source``."""
        from scale_render.body import load_body

        if self.kind == "smpl":
            if not self.smpl_model or not Path(self.smpl_model).is_file():
                raise InputError(
                    source,
                    f"made with the SMPL model '{self.smpl_model}', which is not there "
                    "(it is the user's file and is not copied)",
                )
            if self.smpl_sha256 and file_sha256(self.smpl_model) != self.smpl_sha256:
                raise InputError(source, f"made with an SMPL model whose SHA-256 differs from '{self.smpl_model}' now")
            return load_body("smpl", self.smpl_model)
        return load_body("anny", phenotype=self.phenotype or None)


def dataset_body(meta: dict, source: str | Path) -> BodySpec:
    """The body a packed dataset was made with (``body`` in its meta.json; older sets: the
    neutral Anny, or an SMPL body that must be named again)."""
    if "body" in meta:
        return BodySpec.from_dict(meta["body"], source)
    return BodySpec(meta.get("body_model", "anny"))


def run_body(run: str | Path) -> BodySpec:
    """The body a run was trained on (its ``body.json``; runs before it: the neutral Anny)."""
    path = Path(run) / BODY_FILE
    if not path.exists():
        return BodySpec()
    try:
        values = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(path, f"not readable JSON ({err})") from None
    return BodySpec.from_dict(values, path)


def check_same_body(recorded: BodySpec, body, source: str | Path) -> None:
    """Refuse a loaded body that is not the one ``source`` was made with."""
    given = BodySpec.of(body)
    if not recorded.same_body(given):
        raise InputError(source, f"made with the body {recorded.describe()}, not {given.describe()}")
