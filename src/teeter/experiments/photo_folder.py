"""A photo folder and reading it (:func:`load_photos`): real photographs of towers with their
labels and, optionally, people's and other judges' answers.

A photo folder (:func:`load_photos`) holds the pictures, in ``images/`` or, where there is no such
folder, beside the CSV files, and

- ``labels.csv``: ``image,falls``, one row per photo; ``image`` the file name inside the pictures
  folder, ``falls`` 1 when the real tower fell, 0 when it stood;
- optionally ``humans.csv``: ``image`` and one column per person, 1 = said it falls, 0 = said it
  stands, blank = gave no answer;
- optionally ``vlms.csv``: ``image`` and one column per vision-language model (or any other
  judge), coded the same way.

Each reference file lists exactly the photos of labels.csv. This is the layout of the shared
folder ``../shared/real/lerer-photos`` (Lerer, Gross and Fergus 2016's photos, with the answers
Schulze Buschoff et al. 2025 collected). How a model is scored on one is :mod:`teeter.experiments.real`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from teeter.base.errors import TeeterError

LABELS = "labels.csv"
HUMANS = "humans.csv"
VLMS = "vlms.csv"
IMAGES = "images"
"""The pictures' subfolder; without one, the pictures lie in the photo folder itself."""
PICTURE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp", ".bmp", ".tif", ".tiff")
"""Files counted as pictures when counting those labels.csv leaves out."""

CITATIONS = (
    "Lerer, Gross and Fergus, “Learning Physical Intuition of Block Towers by Example”, ICML 2016 "
    "(the photographs and what the real towers did).",
    "Schulze Buschoff, Akata, Bethge and Schulz, “Visual cognition in multimodal large language "
    "models”, Nature Machine Intelligence 2025 (this subset of photos and the people's and "
    "vision-language models' answers).",
)
"""The two papers behind the shared photo folder, cited wherever results on it are reported."""


class PhotoError(TeeterError, ValueError):
    """A photo folder that cannot be scored: missing files, bad labels, unknown photos."""


@dataclass(frozen=True)
class Photos:
    """A checked photo folder: where its pictures are, their labels and any reference answers."""

    folder: Path
    pictures: Path
    """The folder the ``image`` names are relative to (``folder/images`` or ``folder``)."""
    labels: pd.DataFrame
    """``image`` (str), ``falls`` (int 0/1), in labels.csv's order."""
    humans: pd.DataFrame | None
    """One row per photo (index ``image``, labels' order), one float column per person: 1, 0 or NaN."""
    vlms: pd.DataFrame | None
    """As ``humans``, one column per model."""
    unlabelled: int = 0
    """Pictures in the folder that labels.csv does not name (left out)."""

    def paths(self) -> list[Path]:
        return [self.pictures / name for name in self.labels["image"]]


def load_photos(folder: str | Path) -> Photos:
    """The photo folder ``folder`` (layout in the module docstring), every file checked before
    anything is scored: PhotoError naming the first problem otherwise."""
    folder = Path(folder)
    if not folder.is_dir():
        if folder.exists():
            raise PhotoError(
                f"photo folder {folder} is a file; give a folder holding {LABELS} (image,falls) and photos"
            )
        raise PhotoError(
            f"photo folder {folder} does not exist; download the 100 real photos with teeter photos fetch "
            "--out DIR (docs/real.md) and give `photos` DIR"
        )
    if not any(folder.iterdir()):
        raise PhotoError(f"photo folder {folder} is empty; it needs {LABELS} (image,falls) and the photos")
    if not (folder / LABELS).is_file():
        raise PhotoError(
            f"photo folder {folder} has no {LABELS}; write one with the columns image,falls "
            "(1 = the tower fell, 0 = it stood)"
        )
    pictures = folder / IMAGES if (folder / IMAGES).is_dir() else folder
    labels = _read_csv(folder / LABELS)
    if not {"image", "falls"} <= set(labels.columns):
        have = ", ".join(labels.columns)
        raise PhotoError(f"{folder / LABELS} needs the columns image,falls; it has {have}")
    if labels.empty:
        raise PhotoError(f"{folder / LABELS} lists no photos; give one row image,falls per photo")
    _no_duplicates(labels, folder / LABELS)
    falls = _answers(labels["falls"])
    bad = labels["image"][falls.isna()]
    if len(bad):
        value = labels.loc[bad.index[0], "falls"]
        raise PhotoError(
            f"{folder / LABELS}: falls must be 0 or 1 (1 = the tower fell), got {value!r} for {bad.iloc[0]}"
        )
    labels = pd.DataFrame({"image": labels["image"], "falls": falls.astype(int)})
    missing = [name for name in labels["image"] if not (pictures / name).is_file()]
    if missing:
        raise PhotoError(
            f"{len(missing)} of the {len(labels)} photos named in {folder / LABELS} are not in "
            f"{pictures} (the first: {missing[0]}); add them or remove their rows"
        )
    named = {(pictures / name).resolve() for name in labels["image"]}
    unlabelled = sum(
        1 for p in pictures.iterdir() if p.suffix.lower() in PICTURE_SUFFIXES and p.resolve() not in named
    )
    return Photos(
        folder=folder,
        pictures=pictures,
        labels=labels.reset_index(drop=True),
        humans=_reference(folder / HUMANS, labels),
        vlms=_reference(folder / VLMS, labels),
        unlabelled=unlabelled,
    )


def _read_csv(path: Path) -> pd.DataFrame:
    """A CSV file as text cells (blank cells ""), headers and cells stripped."""
    try:
        df = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as e:
        raise PhotoError(f"cannot read {path} as CSV ({type(e).__name__}); write image,... rows") from None
    df.columns = [str(c).strip() for c in df.columns]
    return df.apply(lambda column: column.str.strip())


def _no_duplicates(df: pd.DataFrame, path: Path) -> None:
    dup = df["image"][df["image"].duplicated()]
    if len(dup):
        raise PhotoError(f"{path}: photo {dup.iloc[0]} appears more than once; give one row per photo")


def _answers(column: pd.Series) -> pd.Series:
    """0/1 answers ("0", "1", "0.0", "1.0") as floats; anything else ("", "2", "yes", "true") NaN."""
    values = pd.to_numeric(column, errors="coerce")
    return values.where(values.isin([0, 1]))


def _reference(path: Path, labels: pd.DataFrame) -> pd.DataFrame | None:
    """humans.csv or vlms.csv, checked against the labelled photos; None when the file is absent."""
    if not path.exists():
        return None
    df = _read_csv(path)
    judges = [c for c in df.columns if c != "image"]
    if "image" not in df.columns or not judges:
        raise PhotoError(f"{path} needs the column image and one column per judge (1 = falls, 0 = stands)")
    _no_duplicates(df, path)
    known = set(labels["image"])
    unknown = [name for name in df["image"] if name not in known]
    if unknown:
        raise PhotoError(
            f"{path} names {len(unknown)} photos that {LABELS} does not (the first: {unknown[0]}); "
            f"it must list exactly the photos of {LABELS}"
        )
    absent = [name for name in labels["image"] if name not in set(df["image"])]
    if absent:
        raise PhotoError(
            f"{path} has no row for {len(absent)} photos of {LABELS} (the first: {absent[0]}); "
            "give every photo a row, blank where a judge gave no answer"
        )
    out = df.set_index("image").loc[labels["image"], judges]
    coded = out.apply(_answers)
    bad = coded.isna() & (out != "")
    if bad.to_numpy().any():
        image, judge = bad.stack()[bad.stack()].index[0]
        raise PhotoError(
            f"{path}: the answer of {judge} for {image} is {out.loc[image, judge]!r}; answers are 1 "
            "(falls), 0 (stands) or blank (no answer)"
        )
    return coded.astype(float)
