"""The human study: create a study, serve it to participants in a browser, export and analyse the ratings.

A study is one SQLite file made by :func:`create_study` from a dataset's test split (docs/study.md).
The package holds four parts:

- :mod:`.ratings`: the 1-5 scale, how answers are scored, how a model's p_fall becomes an answer
  (that from :mod:`teeter.judge.ratings`, which the judges use too);
- :mod:`.store`: the study file and its picture folder (create, status, answers, model raters, export),
  gathered from :mod:`.database`, :mod:`.create`, :mod:`.answers`, :mod:`.model_raters` and :mod:`.export`;
- :mod:`.app`: the Flask app participants use (:func:`create_app`, :func:`serve`), its pages in
  ``templates/`` and its CSS and JavaScript in ``static/``;
- :mod:`.analysis`: the paper's human-versus-machine analysis (:func:`analyze`), its numbers in
  :mod:`.agreement`, its figures in :mod:`.figures` and its text in :mod:`.report`.
"""

from teeter.study.analysis import GALLERY_KINDS, PARAMETERS, analyze
from teeter.study.app import CSP, MAX_BODY, create_app, same_origin, serve
from teeter.study.errors import AnswerRejected, StudyError
from teeter.study.ratings import (
    CANNOT_TELL_CHOICES,
    FIRST_BLOCK_RATINGS,
    LABELS,
    RATING_CUTS,
    RATINGS,
    human_credit,
    model_bin,
    model_rater,
    rating_from_p_fall,
)
from teeter.study.store import (
    CLICK_COLUMNS,
    EXPORT_COLUMNS,
    PAPER_PER_GROUP,
    PICTURE_SIZE,
    Click,
    Pictures,
    Progress,
    Subject,
    SubjectStatus,
    add_model,
    connect,
    create_study,
    export_csv,
    fitting_per_group,
    image_path,
    model_ratings_frame,
    pictures_folder,
    progress,
    ratings_frame,
    record_answer,
    sample_assignments,
    study_meta,
    study_pictures,
    study_status,
    subjects_of,
)

__all__ = [
    "CANNOT_TELL_CHOICES",
    "CLICK_COLUMNS",
    "CSP",
    "EXPORT_COLUMNS",
    "FIRST_BLOCK_RATINGS",
    "MAX_BODY",
    "PAPER_PER_GROUP",
    "PICTURE_SIZE",
    "GALLERY_KINDS",
    "LABELS",
    "PARAMETERS",
    "RATINGS",
    "RATING_CUTS",
    "AnswerRejected",
    "Click",
    "Pictures",
    "Progress",
    "StudyError",
    "Subject",
    "SubjectStatus",
    "add_model",
    "analyze",
    "connect",
    "create_app",
    "create_study",
    "export_csv",
    "fitting_per_group",
    "human_credit",
    "image_path",
    "model_bin",
    "model_rater",
    "model_ratings_frame",
    "pictures_folder",
    "progress",
    "ratings_frame",
    "rating_from_p_fall",
    "record_answer",
    "same_origin",
    "sample_assignments",
    "serve",
    "study_meta",
    "study_pictures",
    "study_status",
    "subjects_of",
]
