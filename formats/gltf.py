"""Skeleton animations as binary glTF 2.0 (.glb), written through pygltflib: a plain record of a
node hierarchy and its per-frame rotations, and the writer.  No meaning attached (which skeleton,
which clip: `animgan.ops.canonical_gltf`).

What a file holds: one scene whose single top node (the armature, identity transform) parents the
record's nodes, each with its rest translation (metres, Y up: glTF's own axes) and no rest
rotation; one skin listing every node as a joint, with inverse bind matrices of that rest pose, so
importers (Blender's among them) build an armature from it without a mesh; one animation with a
LINEAR rotation channel per animated node and a LINEAR translation channel for the root, keyed at
frame i / fps seconds.  Every array is float32, little-endian, in one binary chunk.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pygltflib as gl

from animgan.core.files import atomic_write_bytes

UNIT_TOL = 1e-3  # |q| - 1 allowed on input: glTF asks for unit rotation quaternions


class GltfFormatError(ValueError):
    pass


@dataclass(frozen=True)
class SkeletonAnimation:
    """A skeleton and its motion, in glTF's conventions.

    `parents[i]` is node i's parent (-1 for the one root), parents before children; `offsets`
    (N, 3) each node's rest translation from its parent in metres (the root's from the armature);
    `rotations` (T, K, 4) the local rotations x, y, z, w (glTF's order) of the K nodes listed in
    `animated`, per frame; `root_translation` (T, 3) the root node's translation per frame;
    nodes not in `animated` (end sites) keep the identity rotation."""

    names: list[str]
    parents: list[int]
    offsets: np.ndarray
    animated: list[int]
    rotations: np.ndarray
    root_translation: np.ndarray
    fps: float
    name: str = "animation"
    skeleton_name: str = "Armature"

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])


def check(anim: SkeletonAnimation) -> None:
    """Raise GltfFormatError naming the first way `anim` cannot be written."""
    n = len(anim.names)
    if n == 0 or len(anim.parents) != n or np.shape(anim.offsets) != (n, 3):
        raise GltfFormatError(f"{n} names, {len(anim.parents)} parents, offsets {np.shape(anim.offsets)}")
    roots = [i for i, p in enumerate(anim.parents) if p < 0]
    if roots != [0] or any(not 0 <= p < i for i, p in enumerate(anim.parents) if i):
        raise GltfFormatError("the nodes must have one root, node 0, and list parents before children")
    T = anim.n_frames
    if T < 1 or np.shape(anim.rotations) != (T, len(anim.animated), 4):
        raise GltfFormatError(f"rotations {np.shape(anim.rotations)} for {len(anim.animated)} animated nodes")
    if sorted(set(anim.animated)) != sorted(anim.animated) or not all(0 <= i < n for i in anim.animated):
        raise GltfFormatError("animated: distinct node indices")
    if np.shape(anim.root_translation) != (T, 3):
        raise GltfFormatError(f"root_translation {np.shape(anim.root_translation)} for {T} frames")
    if not (np.isfinite(anim.fps) and anim.fps > 0):
        raise GltfFormatError(f"fps {anim.fps}: a rate above 0")
    for what, a in (("offsets", anim.offsets), ("rotations", anim.rotations), ("root", anim.root_translation)):
        if not np.isfinite(a).all():
            raise GltfFormatError(f"{what}: values that are not finite")
    if np.abs(np.linalg.norm(anim.rotations, axis=-1) - 1.0).max(initial=0.0) > UNIT_TOL:
        raise GltfFormatError("rotations: not unit quaternions")


class _Blob:
    """The binary chunk and its buffer views / accessors, built up one array at a time."""

    def __init__(self, g: gl.GLTF2) -> None:
        self.g, self.size = g, 0
        self.parts: list[bytes] = []

    def add(self, data: np.ndarray, kind: str, minmax: bool = False) -> int:
        """Append float32 `data` (rows of one element each) as an accessor of type `kind`."""
        a = np.ascontiguousarray(data, dtype="<f4")
        count = a.shape[0]
        raw = a.tobytes()  # float32 throughout: every view starts 4-byte aligned
        self.g.bufferViews.append(gl.BufferView(buffer=0, byteOffset=self.size, byteLength=len(raw)))
        acc = gl.Accessor(bufferView=len(self.g.bufferViews) - 1, componentType=gl.FLOAT, count=count, type=kind)
        if minmax:  # required on animation inputs
            flat = a.reshape(count, -1)
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        self.g.accessors.append(acc)
        self.parts.append(raw)
        self.size += len(raw)
        return len(self.g.accessors) - 1

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def rest_world(parents: list[int], offsets: np.ndarray) -> np.ndarray:
    """World rest positions (N, 3) of nodes with identity rest rotations."""
    out = np.zeros((len(parents), 3))
    for i, p in enumerate(parents):  # parents first (checked)
        out[i] = offsets[i] + (out[p] if p >= 0 else 0.0)
    return out


def to_gltf(anim: SkeletonAnimation) -> gl.GLTF2:
    """The glTF document of `anim` (its binary blob set), ready to save as .glb."""
    check(anim)
    g = gl.GLTF2(asset=gl.Asset(version="2.0", generator="animgan"))
    blob = _Blob(g)
    n = len(anim.names)
    kids: list[list[int]] = [[] for _ in range(n)]
    for i, p in enumerate(anim.parents):
        if p >= 0:
            kids[p].append(i + 1)  # node 0 of the file is the armature
    g.nodes.append(gl.Node(name=anim.skeleton_name, children=[1]))
    for i in range(n):
        t = [float(x) for x in np.asarray(anim.offsets[i], dtype=np.float64)]
        g.nodes.append(gl.Node(name=anim.names[i], translation=t, children=kids[i]))
    # inverse bind matrices of the rest pose: a pure translation by -rest position, column-major
    ibm = np.tile(np.eye(4), (n, 1, 1))
    ibm[:, :3, 3] = -rest_world(anim.parents, np.asarray(anim.offsets, dtype=np.float64))
    ibm_acc = blob.add(ibm.transpose(0, 2, 1).reshape(n, 16), gl.MAT4)
    g.skins.append(
        gl.Skin(name=anim.skeleton_name, joints=list(range(1, n + 1)), skeleton=0, inverseBindMatrices=ibm_acc)
    )
    g.scenes.append(gl.Scene(name=anim.name, nodes=[0]))
    g.scene = 0

    T = anim.n_frames
    times = blob.add(np.arange(T, dtype=np.float64) / float(anim.fps), gl.SCALAR, minmax=True)
    samplers: list[gl.AnimationSampler] = []
    channels: list[gl.AnimationChannel] = []

    def channel(node: int, path: str, values: np.ndarray, kind: str) -> None:
        out = blob.add(values, kind)
        samplers.append(gl.AnimationSampler(input=times, output=out, interpolation=gl.ANIM_LINEAR))
        channels.append(
            gl.AnimationChannel(sampler=len(samplers) - 1, target=gl.AnimationChannelTarget(node=node + 1, path=path))
        )

    channel(0, "translation", np.asarray(anim.root_translation), gl.VEC3)
    rot = np.asarray(anim.rotations, dtype=np.float64)
    for k, node in enumerate(anim.animated):  # one channel per joint (about 21)
        channel(node, "rotation", rot[:, k], gl.VEC4)
    g.animations.append(gl.Animation(name=anim.name, samplers=samplers, channels=channels))

    data = blob.bytes()
    g.buffers.append(gl.Buffer(byteLength=len(data)))
    g.set_binary_blob(data)
    return g


def to_bytes(anim: SkeletonAnimation) -> bytes:
    """`anim` as the bytes of a .glb file."""
    return b"".join(to_gltf(anim).save_to_bytes())


def write(path: str | os.PathLike, anim: SkeletonAnimation) -> None:
    """Write `anim` to `path` as a .glb, atomically."""
    atomic_write_bytes(path, to_bytes(anim))
