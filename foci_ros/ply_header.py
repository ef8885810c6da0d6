"""The header of a PLY file, parsed without reading its data (cheap on a 1 GB splat).

:func:`read_ply_header` answers what a file holds (vertex count, property names, format);
:func:`parse_header` gives the whole :class:`PlyHeader`, which :func:`foci_ros.ply.load_ply` checks
against the file size before any data is read. Malformed headers raise
:class:`foci_ros.splat.SplatError` naming the line and the problem.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .splat import SplatError

__all__ = ["PlyHeader", "parse_header", "read_ply_header", "MAX_HEADER_BYTES"]

#: The header must end within this many bytes of the start of the file.
MAX_HEADER_BYTES: int = 1 << 20

# PLY scalar type names (as accepted by plyfile) -> numpy dtype codes.
_PLY_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
    "i1": "i1", "u1": "u1", "b1": "u1", "i2": "i2", "u2": "u2",
    "i4": "i4", "u4": "u4", "f4": "f4", "f8": "f8",
}
_FORMATS: tuple[str, ...] = ("ascii", "binary_little_endian", "binary_big_endian")


@dataclass(frozen=True)
class _PlyProperty:
    name: str
    dtype: str  # numpy code of the value type, e.g. "f4"
    len_dtype: str | None = None  # numpy code of the list length; None for scalars

    @property
    def is_list(self) -> bool:
        return self.len_dtype is not None


@dataclass(frozen=True)
class _PlyElement:
    name: str
    count: int
    properties: tuple[_PlyProperty, ...]

    def min_row_bytes(self, fmt: str) -> int:
        """Lower bound on the bytes one row occupies in the data section."""
        if fmt == "ascii":
            # every value is >= 1 character plus >= 1 separator / newline
            return max(1, 2 * len(self.properties))
        return sum(np.dtype(p.len_dtype if p.is_list else p.dtype).itemsize
                   for p in self.properties)


@dataclass(frozen=True)
class PlyHeader:
    """Parsed PLY header.

    Attributes:
        format: ``"ascii"``, ``"binary_little_endian"`` or ``"binary_big_endian"``.
        elements: elements in file order.
        header_bytes: length of the header including the ``end_header`` line.
        file_bytes: total file size.
    """

    format: str
    elements: tuple[_PlyElement, ...]
    header_bytes: int
    file_bytes: int

    def element(self, name: str) -> _PlyElement | None:
        """The element called ``name`` or None."""
        for e in self.elements:
            if e.name == name:
                return e
        return None


def parse_header(path: str | os.PathLike[str]) -> PlyHeader:
    """Parse the header of a PLY file, reading at most :data:`MAX_HEADER_BYTES`.

    Raises:
        SplatError: missing or unreadable file, not a PLY, malformed or truncated header.
    """
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            buf = f.read(8192)
            if buf[:3] != b"ply":
                raise SplatError(f"{path}: not a PLY file (missing 'ply' magic)")
            if buf[3:5] == b"\r\n":
                nl = b"\r\n"
            elif buf[3:4] in (b"\n", b"\r"):
                nl = buf[3:4]
            else:
                raise SplatError(f"{path}: malformed header: unexpected characters after 'ply'")
            marker = nl + b"end_header" + nl
            end = buf.find(marker, 3)
            while end < 0 and len(buf) < MAX_HEADER_BYTES:  # read only as far as needed
                chunk = f.read(min(65536, MAX_HEADER_BYTES - len(buf)))
                if not chunk:
                    break
                buf += chunk
                end = buf.find(marker, max(3, len(buf) - len(chunk) - len(marker)))
    except FileNotFoundError:
        raise SplatError(f"{path}: file not found") from None
    except OSError as e:
        raise SplatError(f"{path}: cannot read file: {e}") from None
    if end < 0:
        raise SplatError(
            f"{path}: truncated or malformed header: no 'end_header' line within "
            f"the first {len(buf)} bytes")
    header_bytes = end + len(marker)
    try:
        text = buf[3 + len(nl):end].decode("ascii")
    except UnicodeDecodeError:
        raise SplatError(f"{path}: malformed header: non-ASCII bytes") from None

    fmt: str | None = None
    elements: list[tuple[str, int, list[_PlyProperty]]] = []
    for lineno, raw in enumerate(text.split(nl.decode("ascii")), start=2):
        line = raw.strip()
        if not line:
            continue
        tok = line.split()
        key = tok[0]

        def bad(msg: str) -> SplatError:
            return SplatError(f"{path}: malformed header line {lineno} ({line!r}): {msg}")

        if key in ("comment", "obj_info"):
            continue
        if fmt is None:
            if key != "format":
                raise bad("expected 'format' first")
            if len(tok) != 3 or tok[1] not in _FORMATS or tok[2] != "1.0":
                raise bad("expected 'format ascii|binary_little_endian|binary_big_endian 1.0'")
            fmt = tok[1]
        elif key == "element":
            if len(tok) != 3:
                raise bad("expected 'element <name> <count>'")
            try:
                count = int(tok[2])
            except ValueError:
                raise bad("element count is not an integer") from None
            if count < 0:
                raise bad("negative element count")
            if any(e[0] == tok[1] for e in elements):
                raise bad(f"duplicate element {tok[1]!r}")
            elements.append((tok[1], count, []))
        elif key == "property":
            if not elements:
                raise bad("property before any element")
            props = elements[-1][2]
            if len(tok) >= 2 and tok[1] == "list":
                if len(tok) != 5 or tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    raise bad("expected 'property list <len_type> <value_type> <name>'")
                if _PLY_TYPES[tok[2]][0] not in "iu":
                    raise bad("list length type must be an integer type")
                prop = _PlyProperty(tok[4], _PLY_TYPES[tok[3]], _PLY_TYPES[tok[2]])
            else:
                if len(tok) != 3 or tok[1] not in _PLY_TYPES:
                    raise bad("expected 'property <type> <name>' with a known type")
                prop = _PlyProperty(tok[2], _PLY_TYPES[tok[1]])
            if any(p.name == prop.name for p in props):
                raise bad(f"duplicate property {prop.name!r}")
            props.append(prop)
        elif key == "format":
            raise bad("duplicate 'format' line")
        else:
            raise bad(f"unknown keyword {key!r}")
    if fmt is None:
        raise SplatError(f"{path}: malformed header: no 'format' line")
    for name, count, props in elements:
        if count > 0 and not props:
            raise SplatError(f"{path}: element {name!r} has {count} rows but no properties")
    return PlyHeader(
        format=fmt,
        elements=tuple(_PlyElement(n, c, tuple(p)) for n, c, p in elements),
        header_bytes=header_bytes,
        file_bytes=size,
    )


def read_ply_header(path: str | os.PathLike[str]) -> tuple[int, list[str], str]:
    """Read only the header of a PLY file (cheap; no vertex data is touched).

    Args:
        path: PLY file.

    Returns:
        ``(n_vertices, property_names, format)``: the ``vertex`` element's
        row count, its property names in file order and the format string
        (``"ascii"``, ``"binary_little_endian"`` or ``"binary_big_endian"``).

    Raises:
        SplatError: if the file is missing, the header is malformed or there
            is no ``vertex`` element.
    """
    hdr = parse_header(path)
    v = hdr.element("vertex")
    if v is None:
        raise SplatError(f"{path}: no 'vertex' element in the PLY header")
    return v.count, [p.name for p in v.properties], hdr.format
