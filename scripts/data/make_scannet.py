#!/usr/bin/env python3
"""Writes the ScanNet + ScanRefer fixture: one scene, `scene0000_00`, whose boxes can be worked
out by hand, in the layout ScanNet, SensReader and ScanRefer publish.

Scene (original ScanNet frame, metres):
  chair  (objectId 0, segment 7):  unit cube [1,2] x [1,2] x [0,1]
  table  (objectId 1, segment 42): box [3,5] x [1,2] x [0,0.5]
  wall   (objectId 2, segment 13): quad on x = 0 (nyu40 1: ScanRefer drops it)
  segment 99: one vertex (2.5, 1.5, 0.25) listed by the chair and then the table group
              (the later group wins: it joins the table's vertices)
  segment 5:  one unannotated vertex far away (must not touch any box)
axisAlignment: a 3-4-5 turn about z (cos 0.8, sin 0.6, about 36.87 deg; not a right angle, so
  an aligned box's corners turned back into a camera do not line up with the camera's axes)
  then +(10, 20, 0): (x, y, z) -> (10 + 0.8x - 0.6y, 20 + 0.6x + 0.8y, z).
  ScanRefer's boxes (aligned frame, min/max over the turned vertices):
  chair: x' in [9.6, 11.0], y' in [21.4, 22.8]  -> centre (10.3, 22.1, 0.5), size (1.4, 1.4, 1)
  table: x' in [11.1, 13.4] (the low end from the segment-99 vertex), y' in [22.6, 24.6]
         -> centre (12.25, 23.6, 0.25), size (2.3, 2.0, 0.5)
Frames (SensReader export, 64x48 colour, fx = fy = 20, cx = 32, cy = 24; OpenCV camera axes:
  camera x = world x, camera y (down) = world -z, camera z (forward) = world +y):
  0: camera at (1.5, -2, 0.5) looking along +y
  1: pose all -inf (as in ScanNet issue #9)      -> skipped
  2: camera at (1.5, -3, 0.5), same orientation
  The sample target is the box of the object's vertices in the camera frame (SPEC 5.1); these
  cameras are square to the original frame, so it is the original box shifted:
  chair in frame 0: centre (0, 0, 3.5), size (1, 1, 1); in frame 2: centre (0, 0, 4.5)
  table in frame 0: x in [1, 3.5], y in [0, 0.5], z in [3, 4] -> centre (2.25, 0.25, 3.5),
         size (2.5, 0.5, 1)
  (The box around ScanRefer's box turned into the camera would be wider: 1.4 * (0.8 + 0.6) =
  1.96 for the chair, 2.3 * 0.8 + 2.0 * 0.6 = 3.04 for the table, both in x.)
  Visibility is tested on ScanRefer's centre: the chair's at (0, 0, 3.5) / (0, 0, 4.5), the
  table's at (2.46, 0.25, 3.53) / (2.46, 0.25, 4.53), all inside the 64x48 image.
The script recomputes every number above with numpy from the files it wrote and stops if one
differs (`check_expected`).

Run: /work/venvs/lerobot/bin/python scripts/data/make_scannet.py   (needs numpy, pillow)
"""
import json
import pathlib
import struct

import numpy as np
from PIL import Image

ROOT = pathlib.Path(__file__).resolve().parents[2] / "datasets" / "scannet"
SCENE = "scene0000_00"


def cube(lo, hi):
    return [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]


def cube_faces(base):
    # 12 triangles over the 8 corners (index bit 2 = x, bit 1 = y, bit 0 = z).
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return [tuple(base + i for i in t) for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]


def write_ply(path, vertices, faces):
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment fixture for stpi-data\n"
        f"element vertex {len(vertices)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = b"".join(struct.pack("<fffBBBB", *v, 128, 128, 128, 255) for v in vertices)
    body += b"".join(struct.pack("<Biii", 3, *f) for f in faces)
    path.write_bytes(header.encode() + body)


def matrix_txt(m):
    return "".join(" ".join(f"{v:f}" for v in row) + "\n" for row in m)


def main():
    scan = ROOT / "scans" / SCENE
    scan.mkdir(parents=True, exist_ok=True)
    chair = cube((1, 1, 0), (2, 2, 1))
    table = cube((3, 1, 0), (5, 2, 0.5))
    wall = [(0, 0, 0), (0, 4, 0), (0, 4, 3), (0, 0, 3)]
    vertices = chair + table + wall + [(2.5, 1.5, 0.25), (100, 100, 100)]
    seg_indices = [7] * 8 + [42] * 8 + [13] * 4 + [99, 5]
    faces = cube_faces(0) + cube_faces(8) + [(16, 17, 18), (16, 18, 19)]
    write_ply(scan / f"{SCENE}_vh_clean_2.ply", vertices, faces)
    (scan / f"{SCENE}_vh_clean_2.0.010000.segs.json").write_text(json.dumps({
        "params": {"kThresh": "0.0001", "segMinVerts": "20", "minPoints": "750",
                   "maxPoints": "30000", "thinThresh": "0.05", "flatThresh": "0.001",
                   "minLength": "0.02", "maxLength": "1"},
        "sceneId": f"{SCENE}_vh_clean_2", "segIndices": seg_indices}))
    (scan / f"{SCENE}.aggregation.json").write_text(json.dumps({
        "sceneId": f"scannet.{SCENE}", "appId": "Aggregator.v2",
        "segGroups": [
            {"id": 0, "objectId": 0, "segments": [7, 99], "label": "chair"},
            {"id": 1, "objectId": 1, "segments": [42, 99], "label": "table"},
            {"id": 2, "objectId": 2, "segments": [13], "label": "wall"},
        ],
        "segmentsFile": f"scannet.{SCENE}_vh_clean_2.0.010000.segs.json"}))
    align = [0.8, -0.6, 0, 10, 0.6, 0.8, 0, 20, 0, 0, 1, 0, 0, 0, 0, 1]
    (scan / f"{SCENE}.txt").write_text(
        "axisAlignment = " + " ".join(f"{v:.6f}" for v in align) + "\n"
        "colorHeight = 48\ncolorWidth = 64\ndepthHeight = 24\ndepthWidth = 32\n"
        "fx_color = 20.0\nfx_depth = 10.0\nfy_color = 20.0\nfy_depth = 10.0\n"
        "mx_color = 32.0\nmx_depth = 16.0\nmy_color = 24.0\nmy_depth = 12.0\n"
        "numColorFrames = 3\nnumDepthFrames = 3\nnumIMUmeasurements = 0\nsceneType = Bedroom\n")

    export = ROOT / "frames" / SCENE
    for sub in ("color", "depth", "pose", "intrinsic"):
        (export / sub).mkdir(parents=True, exist_ok=True)
    k_color = [[20, 0, 32, 0], [0, 20, 24, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    k_depth = [[10, 0, 16, 0], [0, 10, 12, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    eye = np.eye(4).tolist()
    for name, m in (("intrinsic_color", k_color), ("intrinsic_depth", k_depth),
                    ("extrinsic_color", eye), ("extrinsic_depth", eye)):
        (export / "intrinsic" / f"{name}.txt").write_text(matrix_txt(m))
    # Camera x = world x, camera y (down) = world -z, camera z (forward) = world +y.
    rot = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    for i, cam in ((0, (1.5, -2.0, 0.5)), (1, None), (2, (1.5, -3.0, 0.5))):
        if cam is None:
            pose = [[-np.inf] * 4] * 4
        else:
            pose = [rot[r] + [cam[r]] for r in range(3)] + [[0, 0, 0, 1]]
        (export / "pose" / f"{i}.txt").write_text(matrix_txt(pose))
        img = np.full((48, 64, 3), (200, 190, 170), np.uint8)
        img[14:34, 22:42] = (150, 60, 40)  # the chair, roughly where it projects
        Image.fromarray(img).save(export / "color" / f"{i}.jpg", quality=75)
        depth = np.full((24, 32), 3500 + 1000 * (i // 2), np.uint16)
        Image.fromarray(depth).save(export / "depth" / f"{i}.png")

    entries = [
        ("0", "chair", "0", "this is a red chair. it is to the left of the table."),
        ("0", "chair", "1", "a small chair in front of the wall."),
        ("1", "table", "0", "the long low table to the right of the chair."),
        ("2", "wall", "0", "the white wall behind the chair."),
    ]
    ROOT.joinpath("ScanRefer_filtered_val.json").write_text(json.dumps([
        {"scene_id": SCENE, "object_id": o, "object_name": n, "ann_id": a,
         "description": d, "token": d.replace(".", " .").split()}
        for o, n, a, d in entries], indent=1))
    header = ("id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyuClass\tnyu40class\t"
              "eigen13class\tModelNet40\tModelNet10\tShapeNetCore55\tsynsetoffset\twnsynsetid\t"
              "wnsynsetkey\tmpcat40\tmpcat40index")
    rows = ["1\twall\twall\t8277\t1\t12\twall\twall\tWall\t\t\t\t\tn04546855\twall.n.01\twall\t1",
            "2\tchair\tchair\t4646\t5\t4\tchair\tchair\tChair\tchair\tchair\tchair\t03001627\t"
            "n03001627\tchair.n.01\tchair\t3",
            "7\ttable\ttable\t1170\t7\t5\ttable\ttable\tTable\ttable\ttable\ttable\t04379243\t"
            "n04379243\ttable.n.02\ttable\t5"]
    ROOT.joinpath("scannetv2-labels.combined.tsv").write_text("\n".join([header] + rows) + "\n")
    check_expected(scan, export)


# (centre, size) per object, as the docstring works them out.
ALIGNED = {"chair": ((10.3, 22.1, 0.5), (1.4, 1.4, 1.0)),
           "table": ((12.25, 23.6, 0.25), (2.3, 2.0, 0.5))}
IN_CAMERA = {("chair", 0): ((0, 0, 3.5), (1, 1, 1)), ("chair", 2): ((0, 0, 4.5), (1, 1, 1)),
             ("table", 0): ((2.25, 0.25, 3.5), (2.5, 0.5, 1)),
             ("table", 2): ((2.25, 0.25, 4.5), (2.5, 0.5, 1))}
SCANREFER_CENTRE_IN_CAMERA = {("table", 0): (2.46, 0.25, 3.53)}


def box(points):
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (lo + hi) / 2, hi - lo


def check_expected(scan, export):
    """Recomputes the docstring's boxes from the written files, by a different route than the
    Rust reader: numpy over the PLY body, the matrices as text, homogeneous 4x4 inverses."""
    ply = (scan / f"{SCENE}_vh_clean_2.ply").read_bytes()
    end = ply.index(b"end_header\n") + len(b"end_header\n")
    n = int(ply[:end].split(b"element vertex ")[1].split(b"\n")[0])
    rows = np.frombuffer(ply[end:end + 16 * n], dtype=[("xyz", "<f4", 3), ("rgba", "u1", 4)])
    xyz = rows["xyz"].astype(np.float64)
    segs = np.array(json.loads((scan / f"{SCENE}_vh_clean_2.0.010000.segs.json").read_text())
                    ["segIndices"])
    owner = {}
    for g in json.loads((scan / f"{SCENE}.aggregation.json").read_text())["segGroups"]:
        for seg in g["segments"]:
            owner[seg] = g["label"]  # later groups win shared segments
    text = (scan / f"{SCENE}.txt").read_text().split("\n")[0].split(" = ")[1]
    align = np.array([float(v) for v in text.split()]).reshape(4, 4)
    homogeneous = np.hstack([xyz, np.ones((n, 1))])
    for label, (centre, size) in ALIGNED.items():
        mine = homogeneous[[owner.get(s) == label for s in segs]]
        c, sz = box((mine @ align.T)[:, :3])
        assert np.allclose(c, centre, atol=1e-5) and np.allclose(sz, size, atol=1e-5), (label, c, sz)
        for f in (0, 2):
            pose = np.loadtxt(export / "pose" / f"{f}.txt")
            c, sz = box((mine @ np.linalg.inv(pose).T)[:, :3])
            want = IN_CAMERA[(label, f)]
            assert np.allclose(c, want[0], atol=1e-5) and np.allclose(sz, want[1], atol=1e-5), (
                label, f, c, sz)
    pose = np.loadtxt(export / "pose" / "0.txt")
    centre = np.append(ALIGNED["table"][0], 1.0)
    c = (np.linalg.inv(align @ pose) @ centre)[:3]
    assert np.allclose(c, SCANREFER_CENTRE_IN_CAMERA[("table", 0)], atol=1e-5), c


if __name__ == "__main__":
    main()
