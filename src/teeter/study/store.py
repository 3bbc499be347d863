"""The study file and everything read from or written to it, by the modules that hold each part
(docs/study.md): :mod:`.database` (the SQLite schema and connection), :mod:`.create` (making a
study: its subjects, their scenes, its pictures), :mod:`.answers` (what a participant may read and
write), :mod:`.model_raters` (a model's answers, apart from the subjects) and :mod:`.export` (each
subject's progress, the answers as a table and CSV). Their names are gathered here as before.
"""

from __future__ import annotations

from teeter.study.answers import Click as Click
from teeter.study.answers import Pictures as Pictures
from teeter.study.answers import Progress as Progress
from teeter.study.answers import image_path as image_path
from teeter.study.answers import progress as progress
from teeter.study.answers import record_answer as record_answer
from teeter.study.answers import study_pictures as study_pictures
from teeter.study.create import INCOMPLETE as INCOMPLETE
from teeter.study.create import PAPER_PER_GROUP as PAPER_PER_GROUP
from teeter.study.create import PICTURE_SIZE as PICTURE_SIZE
from teeter.study.create import Subject as Subject
from teeter.study.create import create_study as create_study
from teeter.study.create import fitting_per_group as fitting_per_group
from teeter.study.create import pictures_folder as pictures_folder
from teeter.study.create import sample_assignments as sample_assignments
from teeter.study.create import subjects_of as subjects_of
from teeter.study.database import CLICK_COLUMNS as CLICK_COLUMNS
from teeter.study.database import command_line as command_line
from teeter.study.database import connect as connect
from teeter.study.database import study_meta as study_meta
from teeter.study.export import EXPORT_COLUMNS as EXPORT_COLUMNS
from teeter.study.export import SubjectStatus as SubjectStatus
from teeter.study.export import export_csv as export_csv
from teeter.study.export import ratings_frame as ratings_frame
from teeter.study.export import study_status as study_status
from teeter.study.model_raters import add_model as add_model
from teeter.study.model_raters import model_ratings_frame as model_ratings_frame
