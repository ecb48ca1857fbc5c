#!/usr/bin/env python3
"""Read a controller weight blob (docs/blob-format.md): header, weights, CRC check.

Reads format versions 1 and 2 of any problem: version 2 stores the problem as a record
(id, name, constants by name), which this reader decodes without knowing the problem;
a version-1 header (a built-in problem as an enum variant) is upgraded to the version-2
shape exactly as the Rust decoder does. Reads every element type: F32Le (f32), F16Le
(IEEE binary16) and I8RowScaled (int8 matrices with one f32 scale per row, f32 vectors);
the weights are printed as the f32 values the controller computes with (f16 widened,
int8 as s_i * q_ij rounded to f32).

usage: read_blob.py BLOB [--json]     (standard library only)
"""
import json, math, struct, sys, zlib

U, F = "varint", "f64"  # postcard: integers are LEB128 varints, f64 is 8 bytes LE
QUADROTOR = [("mass", F), ("gravity", F), ("beta", F), ("terminal_weight", F),
             ("target", ("array", F, 12)), ("initial_std", F), ("horizon", F), ("steps", U)]
BICYCLES = [("count", U)] + [(k, F) for k in (
    "wheelbase", "steer_max", "accel_max", "radius", "tracking_weight", "interaction_weight",
    "interaction_radius", "terminal_weight", "initial_std", "horizon")] + [("steps", U)]
S = "str"  # postcard: a varint byte length, then UTF-8
COMMON = [  # the fields after the problem, the same in both versions
    ("state_dim", U), ("control_dim", U),
    ("network", [("input_dim", U), ("width", U), ("depth", U), ("rank", U)]),
    ("activation", ("enum", [("LogCosh", None)])),
    ("solver", [("step_size", F), ("tol", F), ("max_iter", U), ("max_halvings", U)]),
    ("bounds", ("seq", [("lower", ("option", F)), ("upper", ("option", F))])),
    ("provenance", [("seed", U), ("epochs", U), ("mode", ("enum", [
        ("Jfb", None), ("Implicit", None), ("Unrolled", [("k", U)]), ("JfbDiagonal", None), ("JfbSteps", [("k", U)])])), ("final_loss", F)]),
    ("payload", [("element", ("enum", [("F32Le", None), ("F16Le", None), ("I8RowScaled", None)])),
                 ("len", U)]),
]
# BlobHeader's fields in order; enums are a varint variant index, then the content.
HEADER = [("problem", [("id", U), ("name", S), ("constants", ("map", S, F))])] + COMMON
HEADER_V1 = [("problem", ("enum", [("Quadrotor", QUADROTOR), ("Bicycles", BICYCLES)]))] + COMMON


def read(buf, pos, kind):
    """Decode one postcard value of `kind` at buf[pos]; returns (value, next position)."""
    if kind == U:
        value = shift = 0
        while True:
            byte = buf[pos]
            pos += 1
            value |= (byte & 0x7F) << shift
            shift += 7
            if byte < 0x80:
                return value, pos
    if kind == F:
        return struct.unpack_from("<d", buf, pos)[0], pos + 8
    if kind == S:
        n, pos = read(buf, pos, U)
        return buf[pos:pos + n].decode("ascii"), pos + n
    if isinstance(kind, list):  # struct: the fields in order, nothing else
        out = {}
        for name, field in kind:
            out[name], pos = read(buf, pos, field)
        return out, pos
    tag = kind[0]
    if tag == "array":  # fixed-size array: the elements, no length
        items = []
        for _ in range(kind[2]):
            item, pos = read(buf, pos, kind[1])
            items.append(item)
        return items, pos
    if tag == "seq":  # sequence: varint length, then the elements
        n, pos = read(buf, pos, U)
        return read(buf, pos, ("array", kind[1], n))
    if tag == "map":  # varint length, then key and value pairs
        n, pos = read(buf, pos, U)
        out = {}
        for _ in range(n):
            key, pos = read(buf, pos, kind[1])
            out[key], pos = read(buf, pos, kind[2])
        return out, pos
    if tag == "option":  # one byte 0 (None) or 1 (Some) before the value
        return (None, pos + 1) if buf[pos] == 0 else read(buf, pos + 1, kind[1])
    index, pos = read(buf, pos, U)  # enum
    name, content = kind[1][index]
    if content is None:
        return name, pos
    value, pos = read(buf, pos, content)
    return {name: value}, pos


def upgrade(header):
    """A version-1 header in the version-2 shape (what the Rust decoder's upgrade gives):
    the model's fields as a record (id = the variant index, constants sorted by name, the
    target as target_0 ... target_11, counts as floats), the bounds as the smallest period
    of all m controls' bounds."""
    ((variant, model),) = header["problem"].items()
    constants = {}
    for key, value in model.items():
        if isinstance(value, list):
            constants.update({f"{key}_{i}": float(v) for i, v in enumerate(value)})
        else:
            constants[key] = float(value)
    record = {"id": ["Quadrotor", "Bicycles"].index(variant), "name": variant.lower(),
              "constants": dict(sorted(constants.items(), key=lambda kv: kv[0].encode()))}
    block, m = header["bounds"], header["control_dim"]
    full = [block[j % len(block)] for j in range(m)]
    period = next(p for p in range(1, m + 1) if all(full[j] == full[j % p] for j in range(m)))
    return {"problem": record, **{k: v for k, v in header.items() if k != "problem"},
            "bounds": full[:period]}


def tensors(net):
    """(name, rows, cols, is_matrix) in parameter order: K0, b0, K1, b1, ..., w, A, c, b."""
    d, w, depth, rank = net["input_dim"], net["width"], net["depth"], net["rank"]
    out = []
    for layer in range(depth):
        out.append((f"K{layer}", w, d if layer == 0 else w, True))
        out.append((f"b{layer}", w, 1, False))
    return out + [("w", w, 1, False), ("A", rank, d, True), ("c", d, 1, False), ("b", 1, 1, False)]


def pad4(n):
    return (n + 3) // 4 * 4


F32_OVERFLOW = 2.0**128 - 2.0**103  # the smallest |x| that rounds to an infinite f32


def f32(x):
    """x rounded to the nearest f32 (as the controller's f32 product s_i * q_ij is)."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def payload_bytes(element, net, n):
    if element == "F32Le":
        return 4 * n
    if element == "F16Le":
        return pad4(2 * n)
    return sum(4 * r + pad4(r * c) if m else 4 * r * c for _, r, c, m in tensors(net))


def zero(pad, what):
    if any(pad):
        sys.exit(f"non-zero padding after {what}")


def read_weights(blob, offset, element, net, n):
    """The weights as f32 values (Python floats), in parameter order."""
    if element == "F32Le":
        return list(struct.unpack_from(f"<{n}f", blob, offset))
    if element == "F16Le":  # binary16 little-endian, then zeros to a multiple of 4
        zero(blob[offset + 2 * n:offset + pad4(2 * n)], "the f16 weights")
        return list(struct.unpack_from(f"<{n}e", blob, offset))
    weights, pos = [], offset  # I8RowScaled, tensor by tensor
    for name, rows, cols, matrix in tensors(net):
        if not matrix:  # a vector: f32
            weights += struct.unpack_from(f"<{rows}f", blob, pos)
            pos += 4 * rows
            continue
        scales = struct.unpack_from(f"<{rows}f", blob, pos)  # one f32 scale per row
        pos += 4 * rows
        q = struct.unpack_from(f"<{rows * cols}b", blob, pos)  # int8, row-major
        zero(blob[pos + rows * cols:pos + pad4(rows * cols)], f"the int8 values of {name}")
        pos += pad4(rows * cols)
        if -128 in q:
            sys.exit(f"int8 value -128 in {name}: the format stores -127 ... 127")
        for i in range(rows):  # as the Rust decoder: every s_i * q_ij a finite f32
            top = max(abs(v) for v in q[i * cols:(i + 1) * cols])
            # s_i (an f32) times |q| <= 127 is exact in a Python float.
            if not math.isfinite(scales[i]) or abs(scales[i] * top) >= F32_OVERFLOW:
                sys.exit(f"weight of {name} row {i} is not finite (scale {scales[i]})")
        weights += [f32(scales[i] * q[i * cols + j]) for i in range(rows) for j in range(cols)]
    return weights


def main():
    blob = open(sys.argv[1], "rb").read()
    if blob[:4] != b"JFBC":
        sys.exit("not a controller blob (magic)")
    (version,) = struct.unpack_from("<H", blob, 4)
    if version not in (1, 2):
        sys.exit(f"unsupported version {version} (this reader reads versions 1 and 2)")
    (crc,) = struct.unpack_from("<I", blob, len(blob) - 4)
    if zlib.crc32(blob[:-4]) != crc:
        sys.exit("checksum mismatch")
    header, end = read(blob, 6, HEADER if version == 2 else HEADER_V1)
    if version == 1:
        header = upgrade(header)
    offset = (end + 3) // 4 * 4  # zero padding to a multiple of 4
    n, element = header["payload"]["len"], header["payload"]["element"]
    size = payload_bytes(element, header["network"], n)
    if offset + size + 4 != len(blob):
        sys.exit("length does not match the header")
    weights = read_weights(blob, offset, element, header["network"], n)
    if "--json" in sys.argv[2:]:
        json.dump({"version": version, "header": header, "payload_offset": offset,
                   "payload_bytes": size, "crc32": crc, "weights": weights}, sys.stdout)
        return
    print(f"version {version}, header {end - 6} bytes, payload at {offset} "
          f"({element}, {size} bytes), crc32 ok")
    for key, value in header.items():
        print(f"  {key}: {value}")
    print(f"  weights[:4] = {weights[:4]}")


if __name__ == "__main__":
    main()
