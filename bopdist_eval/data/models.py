"""Object models: exact PLY vertex reading, models_info, and the mesh (trimesh) on demand, all checked."""

from __future__ import annotations

import itertools
import math
import os
import re
from pathlib import Path

import numpy as np

from bopdist_eval.data.checks import first_non_rotation, id_key, json_dict, json_list, numbers, stacked_numbers
from bopdist_eval.io import DataFileError, read_json

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _parse_ply_header(handle, path: Path):
    """Returns (format, elements, header lines) with elements = [(name, count, [(prop, type or None)])]."""
    first = handle.readline().strip()
    if first != b"ply":
        raise DataFileError(f"{path}:1: not a PLY file (first line {first[:20]!r})")
    fmt, elements, line_number = None, [], 1
    while True:
        raw = handle.readline()
        line_number += 1
        if not raw:
            raise DataFileError(f"{path}:{line_number}: PLY header has no end_header")
        words = raw.decode("ascii", errors="replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        where = f"{path}:{line_number}"
        text = raw.strip()[:60].decode("ascii", errors="replace")
        if words[0] == "format":
            if len(words) < 2:
                raise DataFileError(f"{where}: format line names no format")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise DataFileError(f"{where}: expected 'element NAME COUNT' with a count >= 0, found {text!r}")
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if not elements:
                raise DataFileError(f"{where}: property before any element")
            # List properties (faces) have no fixed size; they are marked with type None.
            is_list = len(words) >= 2 and words[1] == "list"
            if len(words) != (5 if is_list else 3) or not all(t in _PLY_TYPES for t in words[1 + is_list:-1]):
                raise DataFileError(f"{where}: expected 'property TYPE NAME' or 'property list TYPE TYPE NAME' "
                                    f"with PLY types, found {text!r}")
            elements[-1][2].append((words[-1], None if is_list else words[1]))
        elif words[0] == "end_header":
            return fmt, elements, line_number


def _bad_ascii_vertex(lines: list[bytes], columns: list[int], first_line: int, path: Path) -> DataFileError:
    """The error naming the first vertex line of an ASCII PLY that is not numbers (the slow path)."""
    needed = max(columns) + 1
    for offset, raw in enumerate(lines):
        words = raw.split()
        where = f"{path}:{first_line + offset}"
        if len(words) < needed:
            return DataFileError(f"{where}: vertex line has {len(words)} values, expected at least {needed}")
        for column in columns:
            try:
                float(words[column])
            except ValueError:
                text = words[column][:30].decode("ascii", errors="replace")
                return DataFileError(f"{where}: vertex coordinate {text!r} is not a number")
    return DataFileError(f"{path}:{first_line}: vertex lines could not be read as numbers")


def read_ply_vertices(path: str | Path) -> np.ndarray:
    """The vertex coordinates of a PLY file, exactly as the BOP toolkit reads them: (N, 3) float64.

    ASCII values are parsed as float64 from their decimal text (trimesh parses them as
    float32 when the property type is ``float``, which moves points by up to ~1e-6 mm and
    would make metrics differ from the reference); binary values are widened from their type.
    Every vertex of the file is kept, referenced by a face or not. A file that is truncated, has
    a malformed header, no vertex, or a vertex that is not finite raises DataFileError naming
    the line (ASCII) or the vertex (binary).
    """
    return _read_ply_vertices(Path(path))[0]


def _read_ply_vertices(path: Path):
    """(vertices (N, 3) float64, format, elements, number of header lines) of a PLY file."""
    try:
        handle = open(path, "rb")
    except FileNotFoundError:
        raise DataFileError(f"{path}: model file not found") from None
    with handle:
        fmt, elements, header_lines = _parse_ply_header(handle, path)
        if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
            raise DataFileError(f"{path}: unknown PLY format {fmt!r}")
        if not elements or elements[0][0] != "vertex":
            raise DataFileError(f"{path}: the first PLY element must be 'vertex'")
        _, count, props = elements[0]
        names = [name for name, _ in props]
        missing = [axis for axis in "xyz" if axis not in names]
        if missing:
            raise DataFileError(f"{path}: vertex element has no {'/'.join(missing)} property")
        if any(prop_type is None for _, prop_type in props):
            raise DataFileError(f"{path}: list property in the vertex element is not supported")
        columns = [names.index(axis) for axis in "xyz"]
        if count == 0:
            raise DataFileError(f"{path}: the PLY file has no vertices (element vertex 0)")
        if fmt == "ascii":
            vertices, lines = _ascii_vertices(handle, count, columns, header_lines, path)
        else:
            vertices, lines = _binary_vertices(handle, count, props, fmt, path), None
        later = [(name, n) for name, n, _ in elements[1:] if n > 0]
        left = _bytes_left(handle)
        if later and not left:
            raise DataFileError(f"{path}: the file ends after the vertices, before its {later[0][1]} "
                                f"{later[0][0]} entries (the file is truncated)")
        _check_room_after_vertices(elements[1:], fmt, left, path)
    bad = np.flatnonzero(~np.isfinite(vertices).all(axis=1))
    if len(bad):
        where = f"{path}:{header_lines + 1 + int(bad[0])}" if lines else f"{path}: vertex {int(bad[0])}"
        raise DataFileError(f"{where}: vertex coordinates are not finite ({vertices[bad[0]].tolist()})")
    return vertices, fmt, elements, header_lines


def _bytes_left(handle) -> int:
    """Bytes of the open file after the current position (a header count is checked against it
    before anything is read: ``element vertex 999999999999`` must not allocate or loop)."""
    return max(os.fstat(handle.fileno()).st_size - handle.tell(), 0)


def _check_room_after_vertices(elements, fmt: str, left: int, path: Path) -> None:
    """Raise DataFileError when the elements after the vertices (faces, ...) cannot fit in the
    ``left`` bytes of the file: an ASCII entry takes at least 2 bytes (a value and a newline), a
    binary one at least its fixed properties plus 1 byte per list count."""
    room = left + (fmt == "ascii")  # the last ASCII line may lack its newline
    for name, count, props in elements:
        if fmt == "ascii":
            size = 2
        else:
            size = sum(np.dtype(_PLY_TYPES[prop_type]).itemsize if prop_type else 1 for _, prop_type in props) or 1
        if count * size > room:
            raise DataFileError(f"{path}: the header declares {count} {name} entries, the {left} bytes after the "
                                f"vertices hold at most {room // size} (the file is truncated)")
        room -= count * size


def _ascii_vertices(handle, count: int, columns: list[int], header_lines: int, path: Path):
    """The x, y, z columns of the first ``count`` lines after the header: (count, 3) float64."""
    lines = list(itertools.islice(handle, count))  # stops at the end of the file, whatever the count
    if len(lines) < count or not lines[-1].strip():
        found = len([line for line in lines if line.strip()])
        raise DataFileError(f"{path}:{header_lines + found + 1}: expected {count} vertices, file ends after {found} "
                            "(the file is truncated)")
    try:
        vertices = np.loadtxt(lines, dtype=np.float64, usecols=columns, ndmin=2, comments=None)
    except ValueError:
        raise _bad_ascii_vertex(lines, columns, header_lines + 1, path) from None
    if len(vertices) != count:  # a blank line among the vertices
        raise DataFileError(f"{path}:{header_lines + 1}: expected {count} vertex lines, found {len(vertices)}")
    return vertices, lines


def _binary_vertices(handle, count: int, props, fmt: str, path: Path) -> np.ndarray:
    endian = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    if endian is None:
        raise DataFileError(f"{path}: unknown PLY format {fmt!r}")
    dtype = np.dtype([(name, endian + _PLY_TYPES[prop_type]) for name, prop_type in props])
    left = _bytes_left(handle)
    if left < dtype.itemsize * count:  # checked before reading: a huge count must not allocate
        raise DataFileError(f"{path}: expected {count} vertices, file ends after {left // dtype.itemsize} "
                            "(the file is truncated)")
    data = handle.read(dtype.itemsize * count)
    vertices = np.frombuffer(data, dtype=dtype, count=count)
    return np.stack([vertices[axis].astype(np.float64) for axis in "xyz"], axis=1)


def load_mesh(path: str | Path):
    """The model as a trimesh.Trimesh (faces, normals), vertex order as in the file.

    The file is checked first as :func:`read_ply_vertices` checks it, then its faces: every
    index must name a vertex of the file and no declared face may be missing (trimesh itself
    keeps out-of-range indices and silently drops the faces of a truncated file).
    """
    import trimesh

    path = Path(path)
    vertices, fmt, elements, header_lines = _read_ply_vertices(path)
    try:
        mesh = trimesh.load(str(path), process=False, fix_texture=False, skip_materials=True, force="mesh")
    except Exception as error:  # noqa: BLE001 - trimesh raises many kinds on a malformed file
        raise DataFileError(f"{path}: cannot read the mesh ({type(error).__name__}: {error})") from None
    if not any(name == "face" and count for name, count, _ in elements):
        return mesh  # a point cloud: trimesh gives an empty mesh, callers that need faces say so
    faces = np.asarray(getattr(mesh, "faces", np.empty((0, 3), dtype=np.int64)))
    if len(mesh.vertices) != len(vertices):
        raise DataFileError(f"{path}: the mesh has {len(mesh.vertices)} vertices, the header declares {len(vertices)}")
    _check_faces(faces, len(vertices), fmt, elements, header_lines, path)
    return mesh


def _check_faces(faces: np.ndarray, vertex_count: int, fmt: str, elements, header_lines: int, path: Path) -> None:
    """Faces (F, 3) as read by trimesh against the header: none missing, every index a vertex."""
    declared = next((count for name, count, _ in elements if name == "face"), 0)
    if len(faces) < declared:
        raise DataFileError(f"{path}: {len(faces)} faces read, the header declares {declared} (the file is truncated)")
    bad = np.flatnonzero(((faces < 0) | (faces >= vertex_count)).any(axis=1)) if faces.size else []
    if len(bad):
        index = int(bad[0])
        one_to_one = fmt == "ascii" and len(faces) == declared and [e[0] for e in elements[:2]] == ["vertex", "face"]
        where = f"{path}:{header_lines + vertex_count + 1 + index}" if one_to_one else f"{path}: face {index}"
        raise DataFileError(f"{where}: face {faces[index].tolist()} names a vertex the file does not have "
                            f"({vertex_count} vertices: indices 0 to {vertex_count - 1})")


#: max |last row - (0, 0, 0, 1)| of a stored 4x4 discrete symmetry (BOP writes 0 0 0 1 exactly).
HOMOGENEOUS_ROW_TOLERANCE = 1e-6


def check_symmetries(model_info: dict, where: str) -> None:
    """Raise DataFileError (naming ``where``, e.g. ``models_info.json: obj_id 3``) unless the entry's
    symmetries are what :func:`bopdist_eval.geometry.symmetries.symmetry_transforms` needs (SPEC §1-2).

    symmetries_discrete: a list of 16 finite numbers each, a row-major 4x4 rigid transform (the
    3x3 block a rotation within ``checks.ROTATION_TOLERANCE``, last row 0 0 0 1);
    symmetries_continuous: a list of ``{axis: 3 numbers, not zero, offset: 3 numbers}`` (no offset
    key: the axis goes through the origin; a null offset is an error).
    Absent or null fields are no symmetries.
    """
    discrete = model_info.get("symmetries_discrete")
    if discrete is not None:
        json_list(discrete, f"{where}: symmetries_discrete", "a list of 4x4 transforms")
        flat = stacked_numbers(discrete, 16, lambda i: f"{where}: symmetries_discrete[{i}]")
        matrices = flat.reshape(-1, 4, 4)
        row_defect = np.abs(matrices[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) if len(matrices) else []
        for index, defect in enumerate(row_defect):
            if defect > HOMOGENEOUS_ROW_TOLERANCE:
                raise DataFileError(f"{where}: symmetries_discrete[{index}]: last row is "
                                    f"{matrices[index, 3].tolist()}, expected [0, 0, 0, 1] (a rigid transform)")
        bad = first_non_rotation(matrices[:, :3, :3])
        if bad is not None:
            raise DataFileError(f"{where}: symmetries_discrete[{bad[0]}]: the 3x3 block {bad[1]}")
    continuous = model_info.get("symmetries_continuous")
    if continuous is not None:
        json_list(continuous, f"{where}: symmetries_continuous", "a list of {axis, offset}")
        for index, symmetry in enumerate(continuous):
            item = f"{where}: symmetries_continuous[{index}]"
            json_dict(symmetry, item, "{axis, offset}")
            if "axis" not in symmetry:
                raise DataFileError(f"{item}: missing field 'axis'")
            axis = numbers(symmetry["axis"], 3, f"{item}: axis")
            if not np.linalg.norm(axis) > 0:
                raise DataFileError(f"{item}: axis is [0, 0, 0] (a rotation axis needs a direction)")
            if "offset" in symmetry:  # absent: through the origin (as symmetry_transforms reads it); null is not
                numbers(symmetry["offset"], 3, f"{item}: offset")


def read_models_info(path: str | Path) -> dict[int, dict]:
    """``models_info.json``, checked: {obj_id: entry} with every entry's fields usable.

    Keys are object ids (decimal digits within int64); each entry is an object with a finite
    ``diameter`` > 0 (MSD/MSSD are divided by it: a negative one would make every pose correct)
    and symmetries as :func:`check_symmetries` requires.
    Other fields (bbox, ...) are kept as they are.
    """
    path = Path(path)
    content = json_dict(read_json(path), str(path), "{obj_id: {diameter, ...}}")
    info = {}
    for key, entry in content.items():
        obj_id = id_key(key, str(path), "object id")
        where = f"{path}: obj_id {obj_id}"
        if obj_id in info:
            raise DataFileError(f"{where}: listed twice (keys {key!r} and another)")
        json_dict(entry, where, "an entry {diameter, ...}")
        if "diameter" not in entry:
            raise DataFileError(f"{where}: missing field 'diameter'")
        diameter = entry["diameter"]
        if isinstance(diameter, bool) or not isinstance(diameter, (int, float)) or not math.isfinite(diameter) \
                or diameter <= 0:
            raise DataFileError(f"{where}: diameter must be a finite number > 0 (mm), not {diameter!r}")
        check_symmetries(entry, where)
        info[obj_id] = entry
    return info


_OBJ_FILE = re.compile(r"obj_(\d+)\.ply$")


def model_path(models_dir: Path, obj_id: int) -> Path:
    return Path(models_dir) / f"obj_{obj_id:06d}.ply"


def list_model_ids(models_dir: Path) -> list[int]:
    return sorted(int(m.group(1)) for p in Path(models_dir).glob("obj_*.ply") if (m := _OBJ_FILE.search(p.name)))
