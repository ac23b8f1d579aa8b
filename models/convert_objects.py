#!/usr/bin/env python3
"""Rebuild the 8 benchmark objects (BOP-format PLY models) of the LM-O-like testbed.

Sources (downloaded with the ordinary package clients, never installed):
  * Debian  sweethome3d-furniture 1.8-1   (apt-get download; *.sh3f = zip of OBJ/MTL/JPG)
  * PyPI    robosuite 1.5.1               (pip download --no-deps; the wheel is a zip)

Writes, next to this script (or to --out):
  obj_000001.ply ... obj_000008.ply  binary little-endian PLY, mm, centred at the bbox centre,
                                     x y z nx ny nz (float) red green blue (uchar), triangles
  models_info.json                   BOP models_info (diameter, bbox, symmetries_discrete)
  objects.yaml                       object names and 8-11 surface keypoints (mm)
  contact_objects.png                preview of the 8 objects
ATTRIBUTION.md is hand-written (licences) and is not touched.

Usage (in a venv with requirements-objects.txt installed):
  python convert_objects.py [--out DIR] [--downloads DIR] [--check]
--downloads reuses (or fills) a folder holding the .deb and the .whl, so that a re-run needs
no network. The output is deterministic: the same inputs give the same bytes.
"""
import argparse, glob, io, json, os, subprocess, sys, tempfile, zipfile, heapq
import numpy as np
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
DEB_PKG, DEB_VER = "sweethome3d-furniture", "1.8-1"
RS_PKG, RS_VER = "robosuite", "1.5.1"

# Axis changes into the BOP model frame (z up for upright objects).
YUP = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)   # Sweet Home 3D OBJ: y is up
IDENT = np.eye(3)

# id, name, source, file inside source, axis change, target diameter (mm), target triangles,
# keypoint count, symmetric (180 deg about z, built by mirroring one quadrant)
OBJECTS = [
    dict(id=1, name="teddy", src="sh3d", lib="BlendSwap-CC-0", path="blendswap-cc-0/teddyBear/teddyBear.obj",
         axes=YUP, diameter=110.0, tris=3600, nkp=9, sym=False),
    dict(id=2, name="can", src="robosuite", path="robosuite/models/assets/objects/meshes/can.obj",
         axes=IDENT, diameter=135.0, tris=3200, nkp=8, sym=False),
    dict(id=3, name="cat", src="sh3d", lib="Scopia", path="scopia/cat/cat.obj",
         axes=YUP, diameter=170.0, tris=3600, nkp=10, sym=False),
    dict(id=4, name="drill", src="sh3d", lib="Scopia", path="scopia/perceuse-electrique/perceuse-electrique.obj",
         axes=YUP, diameter=240.0, tris=3800, nkp=11, sym=False),
    dict(id=5, name="rabbit", src="sh3d", lib="Scopia", path="scopia/rabbit/rabbit.obj",
         axes=YUP, diameter=70.0, tris=3200, nkp=9, sym=False),
    dict(id=6, name="cereal", src="robosuite", path="robosuite/models/assets/objects/meshes/cereal.obj",
         axes=IDENT, diameter=165.0, tris=3200, nkp=9, sym=True, axis_kp=("top",)),
    # Sweet Home 3D's marker lies along its z axis (y up); the BOP frame keeps z = long axis.
    dict(id=7, name="marker", src="sh3d", lib="BlendSwap-CC-0", path="blendswap-cc-0/textMarker/textMarker.obj",
         axes=IDENT, diameter=125.0, tris=3200, nkp=10, sym=True, axis_kp=("top", "bottom")),
    dict(id=8, name="stapler", src="sh3d", lib="KatorLegaz", path="katorlegaz/stapler/stapler.obj",
         axes=YUP, diameter=150.0, tris=3600, nkp=10, sym=False),
]
R_Z180 = np.diag([-1.0, -1.0, 1.0])
SYM_Z180 = [-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]


# ----------------------------------------------------------------------------- downloads
def fetch_sources(dl):
    os.makedirs(dl, exist_ok=True)
    debs = glob.glob(os.path.join(dl, f"{DEB_PKG}_{DEB_VER}_all.deb"))
    if not debs:
        subprocess.run(["apt-get", "download", f"{DEB_PKG}={DEB_VER}"], cwd=dl, check=True)
        debs = glob.glob(os.path.join(dl, f"{DEB_PKG}_{DEB_VER}_all.deb"))
    whls = glob.glob(os.path.join(dl, f"{RS_PKG}-{RS_VER}-*.whl"))
    if not whls:
        subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", f"{RS_PKG}=={RS_VER}",
                        "-d", dl], check=True)
        whls = glob.glob(os.path.join(dl, f"{RS_PKG}-{RS_VER}-*.whl"))
    return debs[0], whls[0]


def extract(deb, whl, work):
    subprocess.run(["dpkg", "-x", deb, os.path.join(work, "deb")], check=True)
    furn = os.path.join(work, "deb", "usr", "share", "sweethome3d", "furniture")
    for lib in sorted({o["lib"] for o in OBJECTS if o["src"] == "sh3d"}):
        with zipfile.ZipFile(os.path.join(furn, lib + ".sh3f")) as z:
            z.extractall(os.path.join(work, "sh3d", lib))
    with zipfile.ZipFile(whl) as z:
        z.extractall(os.path.join(work, "rs"), [n for n in z.namelist()
                     if n.startswith("robosuite/models/assets/") or n.startswith("robosuite-")])


def source_path(o, work):
    if o["src"] == "sh3d":
        return os.path.join(work, "sh3d", o["lib"], o["path"])
    return os.path.join(work, "rs", o["path"])


# ----------------------------------------------------------------------------- OBJ / MTL
def parse_mtl(path):
    mats, cur = {}, None
    if not os.path.exists(path):
        return mats
    for line in open(path, encoding="latin-1"):
        t = line.strip().split(None, 1)
        if not t:
            continue
        k, rest = t[0], (t[1] if len(t) > 1 else "")
        if k == "newmtl":
            cur = rest.strip()
            mats[cur] = {"Kd": (0.8, 0.8, 0.8), "map": None}
        elif cur is None:
            continue
        elif k == "Kd":
            mats[cur]["Kd"] = tuple(float(x) for x in rest.split()[:3])
        elif k == "map_Kd":
            mats[cur]["map"] = os.path.normpath(os.path.join(os.path.dirname(path), rest.split()[-1]))
    return mats


def parse_obj(path):
    """V (n,3), T (m,2), parts [{name, f (k,3), ft (k,3) or None, kd (3,), img HxWx3 or None}]"""
    V, T, mats, parts, order, cur = [], [], {}, {}, [], None
    for line in open(path, encoding="latin-1"):
        if line.startswith("v "):
            V.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("vt "):
            T.append([float(x) for x in line.split()[1:3]])
        elif line.startswith("mtllib"):
            mats.update(parse_mtl(os.path.join(os.path.dirname(path), line.split(None, 1)[1].strip())))
        elif line.startswith("usemtl"):
            s = line.split(None, 1)
            cur = s[1].strip() if len(s) > 1 else None
        elif line.startswith("f "):
            vi, ti = [], []
            for tk in line.split()[1:]:
                s = tk.split("/")
                a = int(s[0]); vi.append(a - 1 if a > 0 else len(V) + a)
                if len(s) > 1 and s[1]:
                    b = int(s[1]); ti.append(b - 1 if b > 0 else len(T) + b)
                else:
                    ti.append(-1)
            if cur not in parts:
                parts[cur] = {"f": [], "ft": []}; order.append(cur)
            p = parts[cur]
            for k in range(1, len(vi) - 1):
                p["f"].append([vi[0], vi[k], vi[k + 1]]); p["ft"].append([ti[0], ti[k], ti[k + 1]])
    V = np.array(V, float)
    T = np.array(T, float) if T else np.zeros((0, 2))
    out = []
    for name in order:
        p = parts[name]
        f, ft = np.array(p["f"], int), np.array(p["ft"], int)
        m = mats.get(name, {"Kd": (0.8, 0.8, 0.8), "map": None})
        img = None
        if m["map"] and os.path.exists(m["map"]) and (ft >= 0).all():
            img = np.asarray(Image.open(m["map"]).convert("RGB"), dtype=np.float64) / 255.0
        out.append({"name": name, "f": f, "ft": ft if img is not None else None,
                    "kd": np.array(m["Kd"], float), "img": img})
    return V, T, out


def sample_tex(img, uv):
    """bilinear lookup, wrap in u and v (OBJ v axis points up)"""
    h, w, _ = img.shape
    x = (uv[:, 0] % 1.0) * w - 0.5
    y = (1.0 - (uv[:, 1] % 1.0)) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    xa, xb, ya, yb = x0 % w, (x0 + 1) % w, y0 % h, (y0 + 1) % h
    return (img[ya, xa] * (1 - fx) * (1 - fy) + img[ya, xb] * fx * (1 - fy)
            + img[yb, xa] * (1 - fx) * fy + img[yb, xb] * fx * fy)


class ColouredSurface:
    """the original textured model as a triangle soup, colour available at any surface point"""

    def __init__(self, V, T, parts):
        tris, fcol, uvs, img_id, self.imgs = [], [], [], [], []
        for p in parts:
            n = len(p["f"])
            tris.append(V[p["f"]])
            if p["img"] is not None:
                self.imgs.append(p["img"]); img_id.append(np.full(n, len(self.imgs) - 1))
                uvs.append(T[p["ft"]])
            else:
                img_id.append(np.full(n, -1)); uvs.append(np.zeros((n, 3, 2)))
            fcol.append(np.tile(p["kd"], (n, 1)))
        self.tris = np.concatenate(tris); self.fcol = np.concatenate(fcol)
        self.uvs = np.concatenate(uvs); self.img_id = np.concatenate(img_id)

    def colour(self, fi, bary):
        col = self.fcol[fi].copy()
        for k, img in enumerate(self.imgs):
            sel = self.img_id[fi] == k
            if sel.any():
                col[sel] = sample_tex(img, (self.uvs[fi[sel]] * bary[sel][:, :, None]).sum(1))
        return col

    def sample(self, n, rng):
        e1 = self.tris[:, 1] - self.tris[:, 0]; e2 = self.tris[:, 2] - self.tris[:, 0]
        cr = np.cross(e1, e2); a = np.linalg.norm(cr, axis=1)
        ok = a > 0
        fn = np.zeros_like(cr); fn[ok] = cr[ok] / a[ok, None]
        fi = rng.choice(len(a), n, p=a / a.sum())
        r1, r2 = rng.random(n), rng.random(n)
        s = np.sqrt(r1)
        bary = np.stack([1 - s, s * (1 - r2), s * r2], 1)
        return (self.tris[fi] * bary[:, :, None]).sum(1), fn[fi], self.colour(fi, bary)


# ----------------------------------------------------------------------------- geometry
def weld(V, F, decimals=6):
    key = np.round(V, decimals) + 0.0          # +0.0 turns -0.0 into 0.0
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    F = inv[F]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    # drop exact duplicate faces (same vertex set, same orientation)
    rot = np.argmin(F, axis=1)
    Fc = np.stack([F[np.arange(len(F)), (rot + k) % 3] for k in range(3)], 1)
    _, first = np.unique(Fc, axis=0, return_index=True)
    F = F[np.sort(first)]
    used = np.unique(F)
    remap = -np.ones(len(uniq), int); remap[used] = np.arange(len(used))
    return uniq[used], remap[F]


def bisect_to(V, F, target):
    """conforming longest-edge bisection until the mesh has >= target triangles
    (keeps the surface exactly; makes triangles more uniform for colour baking)"""
    V = [tuple(v) for v in V]
    F = [list(f) for f in F]
    e2f = {}
    def add(fi):
        f = F[fi]
        for k in range(3):
            a, b = f[k], f[(k + 1) % 3]
            e2f.setdefault((min(a, b), max(a, b)), set()).add(fi)
    def rem(fi):
        f = F[fi]
        for k in range(3):
            a, b = f[k], f[(k + 1) % 3]
            s = e2f.get((min(a, b), max(a, b)))
            if s is not None:
                s.discard(fi)
                if not s:
                    del e2f[(min(a, b), max(a, b))]
    def elen(e):
        p, q = V[e[0]], V[e[1]]
        return ((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + (p[2] - q[2]) ** 2) ** 0.5
    for fi in range(len(F)):
        add(fi)
    heap = [(-elen(e), e) for e in e2f]
    heapq.heapify(heap)
    while len(F) < target and heap:
        _, e = heapq.heappop(heap)
        if e not in e2f:
            continue
        a, b = e
        m = len(V)
        V.append(tuple((np.array(V[a]) + np.array(V[b])) / 2.0))
        for fi in sorted(e2f[e]):
            f = F[fi]
            k = [i for i in range(3) if {f[i], f[(i + 1) % 3]} == {a, b}][0]
            p, q, r = f[k], f[(k + 1) % 3], f[(k + 2) % 3]
            rem(fi)
            F[fi] = [p, m, r]; add(fi)
            F.append([m, q, r]); add(len(F) - 1)
            for ne in ((min(p, m), max(p, m)), (min(m, q), max(m, q)), (min(m, r), max(m, r))):
                heapq.heappush(heap, (-elen(ne), ne))
    return np.array(V, float), np.array(F, int)


def decimate(V, F, target):
    import fast_simplification
    Vd, Fd = fast_simplification.simplify(V.astype(np.float64), F.astype(np.int64),
                                          target_reduction=1.0 - target / len(F), agg=7)
    return weld(np.asarray(Vd, float), np.asarray(Fd, int))


def vertex_normals(V, F):
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])   # area-weighted
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    ln[ln == 0] = 1
    return n / ln


def slice_keep(V, F, axis):
    """keep the part with coordinate[axis] >= 0; cut triangles exactly on the plane"""
    outF = []
    Vl = [tuple(v) for v in V]
    cache = {}
    def cut(i, j):
        key = (min(i, j), max(i, j))
        if key not in cache:
            p, q = np.array(Vl[i]), np.array(Vl[j])
            t = p[axis] / (p[axis] - q[axis])
            x = p + t * (q - p); x[axis] = 0.0
            Vl.append(tuple(x)); cache[key] = len(Vl) - 1
        return cache[key]
    d = V[:, axis]
    for f in F:
        s = [d[i] for i in f]
        pos = [x >= 0 for x in s]
        if all(pos):
            outF.append(list(f)); continue
        if not any(x > 0 for x in s):
            continue
        # rotate so that the polygon walk is simple: Sutherland-Hodgman on one plane
        poly = []
        for k in range(3):
            i, j = f[k], f[(k + 1) % 3]
            if d[i] >= 0:
                poly.append(i)
            if (d[i] >= 0) != (d[j] >= 0) and d[i] != 0 and d[j] != 0:
                poly.append(cut(i, j))
        for k in range(1, len(poly) - 1):
            outF.append([poly[0], poly[k], poly[k + 1]])
    V2 = np.array(Vl, float)
    V2[np.abs(V2[:, axis]) < 1e-9, axis] = 0.0
    return weld(V2, np.array(outF, int))


def mirror(V, F, axis):
    M = V.copy(); M[:, axis] = -M[:, axis]
    V2 = np.concatenate([V, M]); F2 = np.concatenate([F, F[:, ::-1] + len(V)])
    return weld(V2, F2)


# ----------------------------------------------------------------------------- colour baking
def bake_colours(Vq, Nq, samples, mean_edge):
    """average of dense texture samples near each vertex (normal-compatible), sRGB uchar"""
    from scipy.spatial import cKDTree
    P, PN, PC = samples
    tree = cKDTree(P)
    r = max(0.6 * mean_edge, 1e-3)
    dist, idx = tree.query(Vq, k=32)
    w = np.exp(-0.5 * (dist / (0.5 * r)) ** 2) * (dist <= r)
    dots = np.abs(np.einsum("ij,ikj->ik", Nq, PN[idx]))
    w = w * (dots > 0.3)
    none = w.sum(1) <= 0
    w[none, 0] = 1.0                           # fall back on the nearest sample
    col = (w[:, :, None] * PC[idx]).sum(1) / w.sum(1, keepdims=True)
    return np.clip(np.round(col * 255.0), 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------- keypoints
def sample_mesh(V, F, n, rng):
    a = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    fi = rng.choice(len(F), n, p=a / a.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    return (V[F[fi]] * bary[:, :, None]).sum(1)


def z_axis_hits(V, F):
    """points where the z axis pierces the surface (x = y = 0)"""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    def cr(p, q):
        return p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]
    d = cr(B - A, C - A)
    ok = np.abs(d) > 1e-12
    O = np.zeros_like(A)
    u = cr(O - A, C - A) / np.where(ok, d, 1)
    v = cr(B - A, O - A) / np.where(ok, d, 1)
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
    z = (A[:, 2] + u * (B[:, 2] - A[:, 2]) + v * (C[:, 2] - A[:, 2]))[hit]
    return np.sort(z)


def keypoints(V, F, n, rng, sym, axis_kp, diam):
    P = np.round(sample_mesh(V, F, 20000, rng), 2)
    if not sym:
        sel = [V[np.argmax(V[:, 2])].round(2)]
        d = np.linalg.norm(P - sel[0], axis=1)
        while len(sel) < n:
            i = int(np.argmax(d)); sel.append(P[i])
            d = np.minimum(d, np.linalg.norm(P - P[i], axis=1))
        return np.array(sel), []
    z = z_axis_hits(V, F)
    sel = []
    if "top" in axis_kp:
        sel.append(np.array([0.0, 0.0, round(z[-1], 2)]))
    if "bottom" in axis_kp:
        sel.append(np.array([0.0, 0.0, round(z[0], 2)]))
    RP = P * np.array([-1.0, -1.0, 1.0])
    far = np.linalg.norm(P - RP, axis=1) >= 0.2 * diam          # pair members well apart
    P, RP = P[far], RP[far]
    d = np.min([np.linalg.norm(P - s, axis=1) for s in sel], axis=0)
    pairs = []
    while len(sel) + 2 <= n:
        i = int(np.argmax(d))
        pairs.append((len(sel), len(sel) + 1))
        sel.append(P[i]); sel.append(RP[i])
        d = np.minimum(d, np.minimum(np.linalg.norm(P - P[i], axis=1), np.linalg.norm(P - RP[i], axis=1)))
    return np.array(sel) + 0.0, pairs


# ----------------------------------------------------------------------------- output
def write_ply(path, V, N, C, F, comment):
    vt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
                   ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    va = np.empty(len(V), vt)
    for k, c in enumerate("xyz"):
        va[c] = V[:, k]; va["n" + c] = N[:, k]
    va["red"], va["green"], va["blue"] = C[:, 0], C[:, 1], C[:, 2]
    ft = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    fa = np.empty(len(F), ft); fa["n"] = 3; fa["i"] = F
    head = ("ply\nformat binary_little_endian 1.0\n" + "".join(f"comment {c}\n" for c in comment)
            + f"element vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
            "property float nx\nproperty float ny\nproperty float nz\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\n"
            f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii")); fh.write(va.tobytes()); fh.write(fa.tobytes())


def read_ply(path):
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    head = data[:end].decode("ascii").split("\n")
    nv = int([l for l in head if l.startswith("element vertex")][0].split()[-1])
    nf = int([l for l in head if l.startswith("element face")][0].split()[-1])
    vt = np.dtype([("p", "<f4", (6,)), ("c", "u1", (3,))])
    va = np.frombuffer(data, vt, nv, end)
    fa = np.frombuffer(data, np.dtype([("n", "u1"), ("i", "<i4", (3,))]), nf, end + nv * vt.itemsize)
    assert (fa["n"] == 3).all()
    return va["p"][:, :3].astype(float), va["p"][:, 3:].astype(float), va["c"].copy(), fa["i"].astype(int)


def diameter(V):
    from scipy.spatial import ConvexHull
    H = V[ConvexHull(V).vertices]
    return float(max(np.linalg.norm(H[i:i + 256, None] - H[None], axis=2).max() for i in range(0, len(H), 256)))


def contact_sheet(path, models):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    fig, axs = plt.subplots(2, 8, figsize=(16, 4.6))
    light = np.array([0.3, -0.5, 0.8]); light /= np.linalg.norm(light)
    for i, (o, V, N, C, F) in enumerate(models):
        for j, yaw in enumerate((np.radians(-35), np.radians(145))):
            ax = axs[j, i]
            el = np.radians(20)
            Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
            Rx = np.array([[1, 0, 0], [0, np.cos(el), -np.sin(el)], [0, np.sin(el), np.cos(el)]])
            Rv = Rx @ Rz                      # view: camera looks along +y after rotation
            W = V @ Rv.T
            fn = np.cross(W[F[:, 1]] - W[F[:, 0]], W[F[:, 2]] - W[F[:, 0]])
            fn /= np.linalg.norm(fn, axis=1, keepdims=True) + 1e-12
            shade = 0.45 + 0.55 * np.abs(fn @ (Rv @ light))
            col = C[F].mean(1) / 255.0 * shade[:, None]
            depth = W[F][:, :, 1].mean(1)
            order = np.argsort(-depth, kind="stable")
            polys = W[F][:, :, [0, 2]][order]
            ax.add_collection(PolyCollection(polys, facecolors=np.clip(col[order], 0, 1), edgecolors="none",
                                             antialiased=False))
            ax.set_xlim(W[:, 0].min(), W[:, 0].max()); ax.set_ylim(W[:, 2].min(), W[:, 2].max())
            ax.set_aspect("equal"); ax.axis("off")
            if j == 0:
                ax.set_title(f"{o['id']} {o['name']}", fontsize=10)
    plt.tight_layout()
    plt.savefig(path, dpi=60, metadata={"Software": None})
    plt.close(fig)


def yaml_objects(objs):
    lines = ["# Benchmark objects of the LM-O-like testbed (generated by convert_objects.py).",
             "# keypoints_mm: points on the model surface in the BOP model frame (mm), in the",
             "# order the keypoint network predicts them.", "objects:"]
    for o in objs:
        lines.append(f"  - id: {o['id']}")
        lines.append(f"    name: \"{o['name']}\"")
        if o["sym"]:
            sw = ", ".join(f"{a}<->{b}" for a, b in o["pairs"])
            fixed = [k for k in range(len(o["kp"])) if all(k not in p for p in o["pairs"])]
            lines.append(f"    # symmetric: 180 deg about z maps this keypoint set onto itself; keypoints {sw}")
            lines.append(f"    # swap (0-based), keypoint(s) {', '.join(map(str, fixed))} on the axis map to themselves.")
        lines.append("    keypoints_mm:")
        for p in o["kp"]:
            lines.append("      - [" + ", ".join(f"{x:.2f}" for x in p) + "]")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- main
def convert(o, work, rng_seed):
    rng = np.random.default_rng(rng_seed)
    V0, T, parts = parse_obj(source_path(o, work))
    used = np.unique(np.concatenate([p["f"].reshape(-1) for p in parts]))
    V0 = V0 @ o["axes"].T
    lo, hi = V0[used].min(0), V0[used].max(0)
    V0 = V0 - (lo + hi) / 2
    V0 = V0 * (o["diameter"] / diameter(V0[used]))
    surf = ColouredSurface(V0, T, parts)
    F0 = np.concatenate([p["f"] for p in parts])
    V, F = weld(V0, F0)
    if not o["sym"]:
        if len(F) > o["tris"]:
            V, F = decimate(V, F, int(o["tris"] * 0.6))
        V, F = bisect_to(V, F, o["tris"])
    else:
        V, F = slice_keep(V, F, 0)
        V, F = slice_keep(V, F, 1)
        assert len(F) <= o["tris"] // 4, "quadrant too dense; decimation would move its seams"
        V, F = bisect_to(V, F, o["tris"] // 4)
        V, F = mirror(V, F, 0)
        V, F = mirror(V, F, 1)
    # BOP frame: origin at the bbox centre (x, y are already symmetric for the mirrored ones)
    lo, hi = V.min(0), V.max(0)
    c = (lo + hi) / 2
    if o["sym"]:
        c[:2] = 0.0
    V = V - c
    surf.tris = surf.tris - c
    N = vertex_normals(V, F)
    samples = surf.sample(400000, rng)
    edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    mean_edge = float(np.linalg.norm(V[edges[:, 0]] - V[edges[:, 1]], axis=1).mean())
    if o["sym"]:
        # colour of a vertex = colour at its canonical representative (x > 0, or x == 0 and
        # y >= 0), so that the colours are exactly invariant under 180 deg about z
        flip = (V[:, 0] < 0) | ((V[:, 0] == 0) & (V[:, 1] < 0))
        Vq, Nq = V.copy(), N.copy()
        Vq[flip] = Vq[flip] @ R_Z180.T; Nq[flip] = Nq[flip] @ R_Z180.T
        C = bake_colours(Vq, Nq, samples, mean_edge)
    else:
        C = bake_colours(V, N, samples, mean_edge)
    V = V.astype(np.float32).astype(float)
    diam = diameter(V)
    kp, pairs = keypoints(V, F, o["nkp"], rng, o["sym"], o.get("axis_kp", ()), diam)
    return V, N, C, F, kp, pairs


def check(out):
    from scipy.spatial import cKDTree
    import trimesh
    info = json.load(open(os.path.join(out, "models_info.json")))
    import yaml
    objs = yaml.safe_load(open(os.path.join(out, "objects.yaml")))["objects"]
    rows, ok = [], True
    for o in objs:
        p = os.path.join(out, f"obj_{o['id']:06d}.ply")
        V, N, C, F = read_ply(p)
        tm = trimesh.load(p, process=False)
        assert len(tm.faces) == len(F) and np.allclose(tm.vertices, V)
        d = diameter(V)
        inf = info[str(o["id"])]
        kp = np.array(o["keypoints_mm"], float)
        _, dist, _ = trimesh.proximity.closest_point(tm, kp)
        kd = np.linalg.norm(kp[:, None] - kp[None], axis=2) + np.eye(len(kp)) * 1e9
        sym_err = None
        for S in inf.get("symmetries_discrete", []):
            S = np.array(S, float).reshape(4, 4)
            W = V @ S[:3, :3].T + S[:3, 3]
            sym_err = float(cKDTree(V).query(W)[0].max())
            kerr = float(cKDTree(kp).query(kp @ S[:3, :3].T + S[:3, 3])[0].max())
            ok &= sym_err <= 1.0 and kerr <= 0.01
        ncol = len(np.unique(C, axis=0))
        c_ok = 60 <= d <= 250 and 1500 <= len(F) <= 4000 and ncol > 10 and dist.max() <= 0.5 \
            and kd.min() >= 0.15 * d and abs(d - inf["diameter"]) < 1e-3 and 8 <= len(kp) <= 11
        ok &= c_ok
        rows.append((o["id"], o["name"], d, len(F), len(V), len(kp), dist.max(), kd.min() / d, ncol,
                     "180 deg about z (max vtx err %.4f mm)" % sym_err if sym_err is not None else "none",
                     "ok" if c_ok else "FAIL"))
    print(f"{'id':>2} {'name':8} {'diam mm':>8} {'tris':>5} {'verts':>5} {'#kp':>3} {'kp-surf mm':>10} "
          f"{'kp min/diam':>11} {'#colours':>8}  symmetry")
    for r in rows:
        print(f"{r[0]:>2} {r[1]:8} {r[2]:8.1f} {r[3]:5d} {r[4]:5d} {r[5]:3d} {r[6]:10.4f} {r[7]:11.2f} {r[8]:8d}  {r[9]}  {r[10]}")
    print("ALL CHECKS PASSED" if ok else "SOME CHECKS FAILED")
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=HERE)
    ap.add_argument("--downloads", default=None, help="folder for (or with) the .deb and .whl")
    ap.add_argument("--check", action="store_true", help="only check the files in --out")
    a = ap.parse_args()
    if a.check:
        sys.exit(0 if check(a.out) else 1)
    with tempfile.TemporaryDirectory() as work:
        deb, whl = fetch_sources(a.downloads or os.path.join(work, "dl"))
        extract(deb, whl, work)
        info, yobjs, models = {}, [], []
        for o in OBJECTS:
            V, N, C, F, kp, pairs = convert(o, work, 1000 + o["id"])
            write_ply(os.path.join(a.out, f"obj_{o['id']:06d}.ply"), V, N, C, F,
                      [f"metapose object {o['id']} '{o['name']}', see ATTRIBUTION.md"])
            lo, hi = V.min(0), V.max(0)
            e = {"diameter": round(diameter(V), 6),
                 "min_x": round(float(lo[0]), 6), "min_y": round(float(lo[1]), 6), "min_z": round(float(lo[2]), 6),
                 "size_x": round(float(hi[0] - lo[0]), 6), "size_y": round(float(hi[1] - lo[1]), 6),
                 "size_z": round(float(hi[2] - lo[2]), 6)}
            if o["sym"]:
                e["symmetries_discrete"] = [SYM_Z180]
            info[str(o["id"])] = e
            yobjs.append(dict(o, kp=kp, pairs=pairs))
            models.append((o, V, N, C, F))
            print(f"obj {o['id']} {o['name']}: {len(F)} triangles, diameter {e['diameter']:.1f} mm", flush=True)
        with open(os.path.join(a.out, "models_info.json"), "w") as fh:
            json.dump(info, fh, indent=2, sort_keys=False); fh.write("\n")
        with open(os.path.join(a.out, "objects.yaml"), "w") as fh:
            fh.write(yaml_objects(yobjs))
        contact_sheet(os.path.join(a.out, "contact_objects.png"), models)
    sys.exit(0 if check(a.out) else 1)


if __name__ == "__main__":
    main()
