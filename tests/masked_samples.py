"""Real photos of cloth with masks made by the datasets' own authors, from eight public
sources (tests/data/README.md: repository, commit, licence, sha256 of every file).

The files are never committed: they are looked for, unchanged, in ``shared/data/cloth/
<source>/`` beside the repository and in ``tests/data/cloth/<source>/`` (sha256-checked; a
test skips, naming the file, when it is in neither). Each photo gives one garment: the
largest garment of the photo (its largest connected region, for label maps and polygon
sets); the prompt is its bounding box grown by 3 % of the picture's longer side. The rule
was fixed before any segmenter ran on the photos.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from xml.etree import ElementTree

import cv2
import numpy as np

import ccp_samples
import cloth_samples
from public_files import public_file

FILES = {  # source -> file -> sha256
    "cihp": {
        "0002190.jpg": "6fdd3d736c865f098279cf3c5f09138835f3d40eb59ebf13c1959eb4e43dcae7",
        "0002190.png": "c0eb3ddbb562023a3bf73d17a90cda7bad254ecb0048728ccdcdf6c4c93b4291",
        "0005008.jpg": "1e39e929cac2874d653a17c9cfc56f6df062637d790042a424a32253c5aa4f84",
        "0005008.png": "dbec705eb076374ad99618463c8dedd85d3e4d8e4d467d1b09f0c2d7363349de",
        "0012008.jpg": "32fb2ff9a9c6ca10f5f054e906614dbf50a1084e9d79b19c387ec9e276c00d65",
        "0012008.png": "0eacf2b35baeb2b6012e86ff24eeccc1d511a57436d6c62aefacb28917efe354",
        "0026375.jpg": "69f7db06fb9635cd5357b17741806bb2021c80b2084c189e622b316e48b29531",
        "0026375.png": "ff477c6585bcc4d4f2b8e92c2d284096270ba9cbeb414f8d7e11defc47677e07",
        "0032190.jpg": "f0667f6888376c5b272a7b8d8a5c2b578c7c465b8f0b202c0515ab441dbf47f5",
        "0032190.png": "ee8f4d3a682b1c27f140831acba84e623a50920fbeeebbab205c633e6abb81be",
    },
    "fashionpedia": {
        "000000009813.jpg": "1c4bf58ddf041ffc786109ca0072ac1c1df63119cb8b310966683017579158ba",
        "000000010223.jpg": "703af25647143757cbba117f0b684abeb0526e3bf5fbde2c87939b20ae9b2e53",
        "sample.json": "7ac637243cb4e8a00e3feea40983fabddeea2de69a468ff9dcd521932be4355b",
    },
    "viton_pfafn": {
        f"{kind}/{n}.jpg": sha
        for kind, table in (
            (
                "test_clothes",
                {
                    "003434_1": "65347e69299bc93f1012391b472ac4b0004b56fb444224a24d4208a99b25e3dc",
                    "006026_1": "2c4a8e4ec5d3c321a4eaedad3a611267b02c20f1104f61bf8a161572e7f6e561",
                    "010567_1": "e68386c8047074ee6b55961941a1273782efdd8415b5deaedd34aebc8d0feff2",
                    "014396_1": "6ce906339b1b239df1df1db57f5ec71c044346c936bb1a42db54314b96b516b9",
                    "017575_1": "83e35f3183be03d3b1b078f96bfe8c39c978ebb3706c861df699085e136e1d29",
                    "019119_1": "15ad6ffd43a121a0888db707600042544b209489a88581519aa368c3e88962ed",
                },
            ),
            (
                "test_edge",
                {
                    "003434_1": "c9aef1e9935e949562f42b010296b47f098dc9e5e85cecb2cce79e36dfe8d5b1",
                    "006026_1": "df0351bf796a4483ff60ac8553b775540134db8708a277abbcfc4f4d8c7b8b87",
                    "010567_1": "2a2a21c35e0c9e4dd7de9af8a1d7867f26c097135c24ee46af9e9a1068a4613b",
                    "014396_1": "2f5b49d0429edf0cb889c69010b16d6e0effb117d31e36ac3181a26cdd2b701b",
                    "017575_1": "f562827c4ccf592ffd7a76bac9d6e96c43b24708ead6a3785fe8961eaa6cae06",
                    "019119_1": "d7d2ee9bf6ea9d109321091a89667659a3442298aeb0b54804cbc28003eb77db",
                },
            ),
        )
        for n, sha in table.items()
    },  # fmt: skip
    "jssegannot": {
        "1.jpg": "8fdc234ab060c63a3e06e46b53b04810467d7dc0638be2c35fba924e268d260d",
        "1.png": "fcefc3f4b7ae51512d5562ceda4c6f4cf13f6c184b1f873dcb04ec9653e0d0ce",
    },
    "clopema_annot": {  # the photos are cloth_samples' clopema files
        "cloA00023.yaml": "cb9b809b3bf9f87159dbdcbd907d0d188da92f5b0ec41b0ae1a20035ad1dd6ae",
        "cloA01158.yaml": "a3cc15120c17c37d246eb748797dd349c9af4b212710a553f34f19eeab1e9502",
        "cloA02321.yaml": "0eacdc241f1754206e19ed286309dab2f123efc12e6002df6389d11df3544941",
    },
    "artf_annot": {  # the photo is cloth_samples' aRTF mosaic
        "tshirts-test.xml": "1d4fa9ce295412d56006a654327861a93974a0e15ff4d0773dda98521c17d6eb",
        "towels-test.xml": "aa7029e669129b7880b33cf8bf014c768b50c71711ff09c281107ca488c74fc4",
        "fiftyone-tshirts-sample.png": (
            "bebc226689b8a94974bdafb2e9594c0687697f169e3c43f949e904752b3a550b"
        ),
    },
    "vitonhd": {
        "cloth/00010_00.jpg": "33c965c06f46566adc7fb507f87329ce45a8346ac9ef601c897fd6297ae01c94",
        "cloth-mask/00010_00.jpg": "64f08a8f780e30c9347b171b791b3421fc9415e972d31aca6eec02e4308dbae4",
    },
}
# which sources show cloth without a person (the project's domain) and which people
CLOTH_ONLY = frozenset({"viton_pfafn", "clopema_annot", "artf_annot", "vitonhd"})
# aRTF mosaic tile -> (CVAT file, the dataset frame it shows): found by the keypoint dots
# drawn on the tile, 0.7-2.8 px from that frame's keypoints scaled to the tile, the next
# frame >= 10 px off (the shorts tile matches no frame of these files: left out)
ARTF_TILES = {
    "examples_tl": ("tshirts-test.xml", "test/location_4/tshirts/2023-04-24_14-51-30_rgb_zed.png"),
    "examples_tr": ("towels-test.xml", "test/location_7/towels/2023-04-25_14-49-43_rgb_zed.png"),
    "examples_br": ("tshirts-test.xml", "test/location_6/tshirts/2023-04-24_13-02-22_rgb_zed.png"),
}
CIHP_GARMENTS = (5, 6, 7, 9, 10, 12)  # upper clothes, dress, coat, pants, jumpsuit, skirt
FASHIONPEDIA_GARMENTS = frozenset(range(13))  # shirt .. cape (parts 28-35 lie inside them)
JSSEGANNOT_SHIRT = 6  # the demo's label list calls the denim shirt "skirt"


def _file(source: str, name: str) -> Path:
    return public_file(f"cloth/{source}/{name}", FILES[source][name], "photo or mask")


def _rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _largest_region(mask: np.ndarray) -> np.ndarray:
    n, regions, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8))
    return regions == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])) if n > 1 else mask > 0


def box_around(truth: np.ndarray) -> str:
    ys, xs = np.nonzero(truth)
    h, w = truth.shape
    pad = 0.03 * max(h, w)
    box = (
        max(0, xs.min() - pad),
        max(0, ys.min() - pad),
        min(w, xs.max() + 1 + pad),
        min(h, ys.max() + 1 + pad),
    )
    return ",".join(str(int(v)) for v in box)


def _cihp() -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    for name in sorted(n for n in FILES["cihp"] if n.endswith(".jpg")):
        labels = cv2.imread(str(_file("cihp", name[:-4] + ".png")), cv2.IMREAD_UNCHANGED)
        largest = max(CIHP_GARMENTS, key=lambda v: np.count_nonzero(labels == v))
        yield name[:-4], _rgb(_file("cihp", name)), _largest_region(labels == largest)


def _fashionpedia() -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    data = json.loads(_file("fashionpedia", "sample.json").read_text())
    for image in sorted(data["images"], key=lambda i: i["file_name"]):
        anns = [a for a in data["annotations"] if a["image_id"] == image["id"]]
        ann = max(
            (a for a in anns if a["category_id"] in FASHIONPEDIA_GARMENTS), key=lambda a: a["area"]
        )
        truth = np.zeros((image["height"], image["width"]), np.uint8)
        polys = [np.round(np.reshape(p, (-1, 2))).astype(np.int32) for p in ann["segmentation"]]
        cv2.fillPoly(truth, polys, 1)
        yield image["file_name"][:-4], _rgb(_file("fashionpedia", image["file_name"])), truth > 0


def _viton() -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    for name in sorted(n for n in FILES["viton_pfafn"] if n.startswith("test_clothes/")):
        edge = cv2.imread(str(_file("viton_pfafn", name.replace("test_clothes", "test_edge"))), 0)
        yield name.split("/")[1][:-4], _rgb(_file("viton_pfafn", name)), edge > 127


def _jssegannot() -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    bgr = cv2.imread(str(_file("jssegannot", "1.png")), cv2.IMREAD_COLOR).astype(np.int64)
    ids = bgr[..., 2] | (bgr[..., 1] << 8) | (bgr[..., 0] << 16)
    yield "1", _rgb(_file("jssegannot", "1.jpg")), _largest_region(ids == JSSEGANNOT_SHIRT)


def _poly_c(text: str) -> np.ndarray:
    """The ``poly_c`` vertex list of a CloPeMa annotation (YAML, one ``- [x, y]`` a line)."""
    block = text.split("poly_c:", 1)[1]
    end = re.search(r"^[a-z_]+:", block, re.MULTILINE)  # the next key ends the list
    block = block[: end.start()] if end else block
    rows = re.findall(r"^- \[([-0-9.e]+), ([-0-9.e]+)\]", block, re.MULTILINE)
    return np.round(np.array(rows, float)).astype(np.int32)


def _clopema_annot() -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    """The CloPeMa authors' garment polygons (landmark to landmark, clicked for model fitting)
    of the garments lying flat or wrinkled; a folded garment's polygon is the folded model
    (fold lines inside, parts drawn over each other), not its outline, so it is left out."""
    for name in sorted(FILES["clopema_annot"]):
        text = _file("clopema_annot", name).read_text()
        if re.search(r"^shape: (\S+)$", text, re.MULTILINE).group(1) == "folded":
            continue
        photo = re.search(r"^path_c: (\S+)$", text, re.MULTILINE).group(1)
        path = public_file(f"cloth/clopema/{photo}", cloth_samples.FILES["clopema"][photo], "photo")
        rgb = _rgb(path)
        truth = np.zeros(rgb.shape[:2], np.uint8)
        cv2.fillPoly(truth, [_poly_c(text)], 1)
        yield photo[:-4], rgb, truth > 0


# the README's FiftyOne grid of T-shirt test frames (a screenshot: 3 px gaps, the outer
# tiles cropped): its tile columns and rows, and per tile the frame it shows and the scale
# and offset that map that frame's mask bounding box onto the box drawn on the tile; found
# by fitting every tshirts-test/train frame's box at the grid's one scale and keeping the one
# whose keypoints land on the drawn dots (the 29 frames are consecutive captures; r4c5's box
# could not be read off the tile: left out)
GRID_X = ((0, 259), (262, 525), (527, 790), (793, 1056), (1058, 1321), (1324, 1584))
GRID_Y = ((0, 145), (148, 296), (298, 446), (449, 597), (600, 741))
GRID_TILES = {  # tile -> (location, capture time, scale, x offset px, y offset px)
    "r0c0": ("location_2", "2023-04-24_12-12-37", 0.1197, -5.3, -3.9),
    "r0c1": ("location_2", "2023-04-24_12-12-50", 0.1198, -1.3, -4.0),
    "r0c2": ("location_2", "2023-04-24_12-13-18", 0.1193, -0.8, -3.5),
    "r0c3": ("location_2", "2023-04-24_12-13-35", 0.1201, -1.0, -4.3),
    "r0c4": ("location_3", "2023-04-24_17-01-21", 0.1195, -0.5, -3.9),
    "r0c5": ("location_3", "2023-04-24_17-01-37", 0.1198, -1.4, -4.0),
    "r1c0": ("location_3", "2023-04-24_17-02-31", 0.1188, -4.4, -0.2),
    "r1c1": ("location_3", "2023-04-24_17-02-43", 0.1191, -0.4, -0.5),
    "r1c2": ("location_3", "2023-04-24_17-03-06", 0.1198, -1.0, -0.7),
    "r1c3": ("location_3", "2023-04-24_17-03-17", 0.1200, -1.6, -1.0),
    "r1c4": ("location_3", "2023-04-24_17-03-36", 0.1192, -0.3, -0.9),
    "r1c5": ("location_3", "2023-04-24_17-03-48", 0.1196, -1.6, -0.4),
    "r2c0": ("location_3", "2023-04-24_17-04-03", 0.1202, -5.6, -1.3),
    "r2c1": ("location_3", "2023-04-24_17-04-18", 0.1200, -1.3, -0.6),
    "r2c2": ("location_3", "2023-04-24_17-04-38", 0.1197, -1.1, -0.8),
    "r2c3": ("location_3", "2023-04-24_17-04-49", 0.1196, -0.8, -1.2),
    "r2c4": ("location_3", "2023-04-24_17-05-14", 0.1200, -1.5, -1.2),
    "r2c5": ("location_3", "2023-04-24_17-05-26", 0.1201, -1.7, -1.5),
    "r3c0": ("location_3", "2023-04-24_17-05-51", 0.1199, -5.5, -1.3),
    "r3c1": ("location_3", "2023-04-24_17-06-04", 0.1198, -1.3, -1.2),
    "r3c2": ("location_3", "2023-04-24_17-06-21", 0.1206, -2.0, -1.6),
    "r3c3": ("location_3", "2023-04-24_17-06-34", 0.1196, -1.5, -0.6),
    "r3c4": ("location_3", "2023-04-24_17-06-57", 0.1193, -0.9, -0.4),
    "r3c5": ("location_3", "2023-04-24_17-07-06", 0.1198, -1.6, -0.5),
    "r4c0": ("location_3", "2023-04-24_17-07-34", 0.1197, -5.0, -0.9),
    "r4c1": ("location_3", "2023-04-24_17-07-50", 0.1203, -1.6, -1.5),
    "r4c2": ("location_3", "2023-04-24_17-08-09", 0.1192, -0.7, -0.4),
    "r4c3": ("location_3", "2023-04-24_17-08-57", 0.1197, -1.6, -0.6),
    "r4c4": ("location_3", "2023-04-24_17-09-13", 0.1195, -0.8, -1.2),
}


def _cvat_images(name: str) -> dict[str, ElementTree.Element]:
    root = ElementTree.parse(_file("artf_annot", name)).getroot()
    return {i.get("name"): i for i in root.iter("image")}


def _polygons(image: ElementTree.Element, scale: np.ndarray, offset: np.ndarray) -> list:
    out = []
    for poly in image.iter("polygon"):
        xy = np.array([v.split(",") for v in poly.get("points").split(";")], float)
        out.append(np.round(xy * scale + offset).astype(np.int32))
    return out


def _artf_grid() -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    grid = _rgb(_file("artf_annot", "fiftyone-tshirts-sample.png"))
    images = _cvat_images("tshirts-test.xml")
    for tile, (location, stamp, scale, dx, dy) in GRID_TILES.items():
        (x0, x1), (y0, y1) = GRID_X[int(tile[3])], GRID_Y[int(tile[1])]
        rgb = np.ascontiguousarray(grid[y0:y1, x0:x1])
        image = images[f"test/{location}/tshirts/{stamp}_rgb_zed.png"]
        truth = np.zeros(rgb.shape[:2], np.uint8)
        cv2.fillPoly(truth, _polygons(image, np.array([scale, scale]), np.array([dx, dy])), 1)
        yield f"grid_{tile}", rgb, truth > 0


def _grid_care(name: str, shape_hw: tuple[int, int]) -> np.ndarray:
    """Off the keypoint dots and the box FiftyOne drew over a grid tile."""
    location, stamp, scale, dx, dy = GRID_TILES[name[5:]]
    image = _cvat_images("tshirts-test.xml")[f"test/{location}/tshirts/{stamp}_rgb_zed.png"]
    out = np.ones(shape_hw, np.uint8)
    offset = np.array([dx, dy])
    for point in image.iter("points"):
        x, y = np.array(point.get("points").split(","), float) * scale + offset
        cv2.circle(out, (round(x), round(y)), 6, 0, -1)
    xy = np.vstack(_polygons(image, np.array([scale, scale]), offset))
    cv2.rectangle(out, tuple(xy.min(0)), tuple(xy.max(0)), 0, 3)
    return out > 0


def _artf_annot() -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    """The aRTF authors' cloth polygons (CVAT, semi-automatic, checked by hand), scaled from
    the 2208x1242 frame to its 512x256 tile of the README mosaic (resized whole)."""
    for tile, (xml_name, frame) in ARTF_TILES.items():
        root = ElementTree.parse(_file("artf_annot", xml_name)).getroot()
        image = next(i for i in root.iter("image") if i.get("name") == frame)
        rgb = cloth_samples.frame_bgr("artf", tile)[..., ::-1].copy()
        h, w = rgb.shape[:2]
        scale = np.array([w / int(image.get("width")), h / int(image.get("height"))])
        truth = np.zeros((h, w), np.uint8)
        for poly in image.iter("polygon"):
            xy = np.array([v.split(",") for v in poly.get("points").split(";")], float)
            cv2.fillPoly(truth, [np.round((xy + 0.5) * scale - 0.5).astype(np.int32)], 1)
        yield tile, rgb, truth > 0
    yield from _artf_grid()


def _vitonhd() -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    for name in sorted(n for n in FILES["vitonhd"] if n.startswith("cloth/")):
        mask = cv2.imread(str(_file("vitonhd", name.replace("cloth/", "cloth-mask/"))), 0)
        yield name.split("/")[1][:-4], _rgb(_file("vitonhd", name)), mask > 127


def _ccp() -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    for photo in ccp_samples.PHOTOS:
        label, rgb, truth, _ = ccp_samples.garment(photo)
        yield f"{photo} {label}", rgb, truth


SOURCES = {
    "ccp": _ccp,
    "cihp": _cihp,
    "fashionpedia": _fashionpedia,
    "viton_pfafn": _viton,
    "jssegannot": _jssegannot,
    "clopema_annot": _clopema_annot,
    "artf_annot": _artf_annot,
    "vitonhd": _vitonhd,
}


def care(source: str, name: str, shape_hw: tuple[int, int]) -> np.ndarray | None:
    """Pixels to score, or None for all: the aRTF tiles' coloured keypoint dots, drawn on
    the picture (neither cloth nor background), are left out as in test_segmentation_real."""
    if source != "artf_annot":
        return None
    if name.startswith("grid_"):
        return _grid_care(name, shape_hw)
    circles = json.loads((cloth_samples.POLYGONS / "artf" / "polygons.json").read_text())
    out = np.ones(shape_hw, np.uint8)
    for x, y, r in circles[name]["ignore_circles_xyr"]:
        cv2.circle(out, (x, y), r, 0, -1)
    return out > 0


def photos(source: str) -> list[tuple[str, np.ndarray, np.ndarray, str]]:
    """(name, RGB photo, the authors' mask of its garment, box prompt) of a source."""
    out = []
    for name, rgb, truth in SOURCES[source]():
        assert rgb.shape[:2] == truth.shape and truth.any(), name
        out.append((name, rgb, truth, box_around(truth)))
    return out
