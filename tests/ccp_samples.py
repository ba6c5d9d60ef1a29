"""Street-fashion photos from the Clothing Co-Parsing (CCP) dataset with the masks its
authors drew (pixel-level annotations, one label per pixel; tests/data/README.md).

The files are public and never committed: they are looked for, unchanged, in the
project's ``shared/data/cloth/ccp/`` beside the repository and in ``tests/data/cloth/ccp/``
(sha256-checked; a test skips, naming the file, when it is in neither). Which photos and
which garment: the first photos (0001-0060) whose largest garment of an outer-wear class is
one connected region holding >= 90 % of that label and >= 8 % of the picture; the truth is
that region, the prompt its bounding box grown by 3 % of the picture's longer side. The
rule was fixed before any segmenter ran on them.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import cv2
import numpy as np

from public_files import public_file

LABELS_SHA256 = "fac89afde57ba333106173018c09a087d0466affc149bfde72c6cde3eeaa55bc"
PHOTOS = {  # photo id -> (sha256 of photos/ID.jpg, of annotations/pixel-level/ID.mat)
    "0002": (
        "5b0ae82ddbdf955983f60e3cf8988b7fb9885594d2b7933ae4f7e7bad3a90116",
        "4301dfdb46d4ee1b85f922bc6bfe42a6e4c42e9b79007514dc29ea04ef023955",
    ),
    "0003": (
        "d074c79369230f2ea154caabcb188f91718dc4ee1bf4c15bc0ca150752979b39",
        "f6ca48e645c928e1a75bcb6a067b33d8fed4b4abac775afa570ecdddb628e2b2",
    ),
    "0008": (
        "1226195ad5d368efabf2ce5915291c70b33997155e445016e7b6b89cd3e99374",
        "ff9d2c5bf425d314a98b6edbf20625b1a6c839a80152d20954efae899e5e2829",
    ),
    "0009": (
        "6e4d1497d7db8f348f37c73ec3e8922357dc4b38f8a06f673e99aea414d268e7",
        "d5bbdeaff25f953708305330febed4ece08dcf9f69a3574e4fe226e5a83319d1",
    ),
    "0010": (
        "a3245240837640fe183bb1cf3d24e629c651ff81948e0ad581747077d38a35a7",
        "19c8d0b18fdee2f68a3197195f03340fb21f8faf4f43a8f1d889cf3cfed98969",
    ),
    "0015": (
        "a7b89e75da7c78729b3a796c58f925e650ef39e2012f176c1c2a070a00b16d15",
        "62b7820d61314ff943fb3d1d591bb690d02b6614c28c3beab91dc6a37d2a803d",
    ),
    "0016": (
        "928ec38b0d2053a61acd76da82be8d36e00db7220c39c227d35e7e410fbf960e",
        "b9ecf6f06de86e1952a2998836f46d7999f223372567287e52967ffd0544620e",
    ),
    "0022": (
        "2b105ca1cdbb7b076595043f5e0b7ff9aedfb757f8000b832e3bcdd343a08cda",
        "37fccc310583278e1d35741e2be71568c55eec8007216d263c1b6dce8f770ffe",
    ),
    "0024": (
        "c2b41f2c521114b6ef4c28063dde0282a9345b33a02a8f750dae02934877dcd6",
        "7f9d4621c3618d075d460be54d2e1b70c14f49e858ede49a0f5812352d978b62",
    ),
    "0025": (
        "aa02e6f068876f3d5c600d7541672acb48ce623d176453728f91da399a050ef4",
        "be02536d5d3231856c5f4fbb67107dc63fe3b8cb7d59845e00adb45e15592b8d",
    ),
    "0026": (
        "4fca1f7f0a24cfdc3854b91f7c3e5e0eaf976bf24b06bbcde3cff692089b4f75",
        "4bc2debf3db1b97cd198a9c1b92aadc97b7b1e916a98b32070021c9cfb747aab",
    ),
    "0027": (
        "21f1c82895a91c82b8c244341cface0e6c86c5eedcbb1c131c478445a15ae63d",
        "33929f483403c44d972b11b66adab9ccc7dc5491740c115bee900b697703dad6",
    ),
    "0029": (
        "71d7b980fd12a8179cde1c46d7d3d79d0b64f66efb511edfb2bec1136dd2eae7",
        "c47ca9ca2acb7e0f00d5ee062746d29fd0a3a2c16c3e819fcc1441ebf49a9d3c",
    ),
    "0031": (
        "3396af92de42882b1aba234bf71a494de4793588026879e246cf8ad421d4eeed",
        "8b596b4b1468477ee2c7106bc337542152f1a7c4bf3a183678f610377ea3d67d",
    ),
    "0043": (
        "2138f88be76457954bde807839a4c47467d7aca97561498401f95e4877860ade",
        "519696d46a54ee7e989f64ec3148296f47dfad6beffc61bdf30bd16e46f0b081",
    ),
    "0045": (
        "f448e23af24eba9421f58390099c1ac7eb8b635d1470b97eea2de0f026e6699a",
        "4212b9e7dfe90926d65e3d4d8dab18a4d72f9cb743659376138ec170d3c19417",
    ),
    "0049": (
        "75e6950dc9f4e1b8b1178b36fca7dbac2fd0386cb8d30d9b93fc6b1635515735",
        "3b39f7316b34f335f3298c9ac7a2d712109b0d7a87dd7bcb64aacaf9f7586d7d",
    ),
    "0052": (
        "9c87b2c826ef42f7f10dc97b4deecc6f051577b524a6183433a57ab3cbe81299",
        "0c0eae63f4c15e12c8b7721b785965cae96fae7be2ab39f036384d25ba3daa18",
    ),
    "0053": (
        "1c57e460781926a53d090d51e9bb49099d5b7b6eb2e069da39242fd7a0b01612",
        "eb775067ac28ebd81eecdf775be115bbfd78622acb07c5dbd6810ea1f8c56fd9",
    ),
    "0059": (
        "9294b4e845aab171439dd2ec34e870025eadce113cfca7d82539f31be6fd0e59",
        "5ed86095b0c28f5d84affcae97d221601ed035527e182195d4323eedc1f84757",
    ),
    "0060": (
        "6637237f9cbb90bc53f5c34405f05b24fd959c8b21253385c84386830d811cdd",
        "15d06ad756a8149cb6156213aa8c5257ef070a2a74f9532b33d74ebb9c54a328",
    ),
}
GARMENTS = frozenset(
    [
        "blazer",
        "blouse",
        "cape",
        "cardigan",
        "coat",
        "dress",
        "hoodie",
        "jacket",
        "jumper",
        "romper",
        "shirt",
        "suit",
        "sweater",
        "sweatshirt",
        "t-shirt",
        "top",
        "vest",
    ]
)


def _file(name: str, sha256: str) -> Path:
    return public_file(f"cloth/ccp/{name}", sha256, "CCP file")


@cache
def _label_names() -> tuple[str, ...]:
    from scipy.io import loadmat

    cells = loadmat(_file("label_list.mat", LABELS_SHA256))["label_list"][0]
    return tuple(str(c[0]) if len(c) else "" for c in cells)


def garment(photo: str) -> tuple[str, np.ndarray, np.ndarray, str]:
    """(garment label, RGB photo, the authors' mask of that garment, box prompt)."""
    from scipy.io import loadmat

    jpg_sha, mat_sha = PHOTOS[photo]
    labels = loadmat(_file(f"{photo}.mat", mat_sha))["groundtruth"]
    names = _label_names()
    values, counts = np.unique(labels, return_counts=True)
    count, value = max((c, v) for v, c in zip(values, counts, strict=True) if names[v] in GARMENTS)
    n, regions, stats, _ = cv2.connectedComponentsWithStats((labels == value).astype(np.uint8))
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    truth = regions == largest
    assert truth.sum() >= 0.9 * count and truth.sum() >= 0.08 * truth.size  # the rule above
    rgb = cv2.cvtColor(cv2.imread(str(_file(f"{photo}.jpg", jpg_sha))), cv2.COLOR_BGR2RGB)
    assert rgb.shape[:2] == truth.shape
    ys, xs = np.nonzero(truth)
    pad = 0.03 * max(truth.shape)
    h, w = truth.shape
    box = (
        max(0, xs.min() - pad),
        max(0, ys.min() - pad),
        min(w, xs.max() + 1 + pad),
        min(h, ys.max() + 1 + pad),
    )
    return names[value], rgb, truth, ",".join(str(int(v)) for v in box)
