"""The LIBERO tasks midas runs and their reset distributions; importable without the libero extra.

Four of LIBERO's suites: LIBERO-Long (``libero_10``, the paper's benchmark), LIBERO-Object and LIBERO-Spatial
(``libero_object``, ``libero_spatial``: pick-and-place tasks a LIBERO generalist can be pretrained on, never on
LIBERO-Long's), and the 25 tasks of LIBERO-90 (``libero_90``) set in LIBERO-Long's scenes that midas has scripts for
(split ``LIBERO-90-Long-scenes``: single steps of LIBERO-Long's tasks, such as one object into the basket or the
stove turned on). midas names a task ``libero-10-<i>``, ``libero-object-<i>``, ``libero-spatial-<i>`` or
``libero-90-<i>``, with ``i`` LIBERO's task id in the suite's default order (0-9; 0-89 for LIBERO-90); LIBERO's own
name (the BDDL file's stem) is accepted too. The instruction is the BDDL file's ``:language`` as LIBERO reads it
(lower case; tests/test_libero_env.py checks this table against the environment's).

A LIBERO episode starts from one of the task's 50 canonical initial states (LIBERO's ``.pruned_init`` files, the
states its benchmark evaluates on). Reset specs: ``full`` (the default: an init state drawn by the env's seed),
``fixed[:I]`` (always init state I, default 0).
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from midas.errors import MidasError

NUM_INIT_STATES = 50

# LIBERO's task name and the BDDL :language of each libero_10 task, in LIBERO's order (task order index 0).
_LIBERO_10 = (
    ("LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket",
     "put both the alphabet soup and the tomato sauce in the basket"),
    ("LIVING_ROOM_SCENE2_put_both_the_cream_cheese_box_and_the_butter_in_the_basket",
     "put both the cream cheese box and the butter in the basket"),
    ("KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it", "turn on the stove and put the moka pot on it"),
    ("KITCHEN_SCENE4_put_the_black_bowl_in_the_bottom_drawer_of_the_cabinet_and_close_it",
     "put the black bowl in the bottom drawer of the cabinet and close it"),
    ("LIVING_ROOM_SCENE5_put_the_white_mug_on_the_left_plate_and_put_the_yellow_and_white_mug_on_the_right_plate",
     "put the white mug on the left plate and put the yellow and white mug on the right plate"),
    ("STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_back_compartment_of_the_caddy",
     "pick up the book and place it in the back compartment of the caddy"),
    ("LIVING_ROOM_SCENE6_put_the_white_mug_on_the_plate_and_put_the_chocolate_pudding_to_the_right_of_the_plate",
     "put the white mug on the plate and put the chocolate pudding to the right of the plate"),
    ("LIVING_ROOM_SCENE1_put_both_the_alphabet_soup_and_the_cream_cheese_box_in_the_basket",
     "put both the alphabet soup and the cream cheese box in the basket"),
    ("KITCHEN_SCENE8_put_both_moka_pots_on_the_stove", "put both moka pots on the stove"),
    ("KITCHEN_SCENE6_put_the_yellow_and_white_mug_in_the_microwave_and_close_it",
     "put the yellow and white mug in the microwave and close it"),
)
# LIBERO-Object: one object of the floor scene into the basket; "pick the X and place it in the basket"
_LIBERO_OBJECT = tuple(
    (f"pick_up_the_{thing.replace(' ', '_')}_and_place_it_in_the_basket",
     f"pick the {thing} and place it in the basket")
    for thing in ("alphabet soup", "cream cheese", "salad dressing", "bbq sauce", "ketchup", "tomato sauce", "butter",
                  "milk", "chocolate pudding", "orange juice"))
# LIBERO-Spatial: one of two identical black bowls, told apart by where it stands, onto the plate
_LIBERO_SPATIAL = tuple(
    (f"pick_up_the_black_bowl_{where}_and_place_it_on_the_plate", f"pick the akita black bowl {words} and place it on"
     " the plate")
    for where, words in (
        ("between_the_plate_and_the_ramekin", "between the plate and the ramekin"),
        ("next_to_the_ramekin", "next to the ramekin"),
        ("from_table_center", "from table center"),
        ("on_the_cookie_box", "on the cookies box"),
        ("in_the_top_drawer_of_the_wooden_cabinet", "in the top layer of the wooden cabinet"),
        ("on_the_ramekin", "on the ramekin"),
        ("next_to_the_cookie_box", "next to the cookies box"),
        ("on_the_stove", "on the stove"),
        ("next_to_the_plate", "next to the plate"),
        ("on_the_wooden_cabinet", "on the wooden cabinet")))
# LIBERO-90: the tasks set in LIBERO-Long's nine scenes that midas has scripts for (a pretraining split for a
# generalist whose prior covers LIBERO-Long's scenes and sub-skills; LIBERO-90 never contains a LIBERO-10 task).
# LIBERO's task id in libero_90 (task order index 0) -> its name (its language is the name's words after the scene).
_LIBERO_90_IDS = {
    19: "KITCHEN_SCENE3_put_the_moka_pot_on_the_stove", 20: "KITCHEN_SCENE3_turn_on_the_stove",
    22: "KITCHEN_SCENE4_close_the_bottom_drawer_of_the_cabinet",
    24: "KITCHEN_SCENE4_put_the_black_bowl_in_the_bottom_drawer_of_the_cabinet",
    33: "KITCHEN_SCENE6_close_the_microwave", 38: "KITCHEN_SCENE8_put_the_right_moka_pot_on_the_stove",
    39: "KITCHEN_SCENE8_turn_off_the_stove",
    **{46 + i: f"LIVING_ROOM_SCENE1_pick_up_the_{thing}_and_put_it_in_the_basket"
       for i, thing in enumerate(("alphabet_soup", "cream_cheese_box", "ketchup", "tomato_sauce"))},
    **{50 + i: f"LIVING_ROOM_SCENE2_pick_up_the_{thing}_and_put_it_in_the_basket"
       for i, thing in enumerate(("alphabet_soup", "butter", "milk", "orange_juice", "tomato_sauce"))},
    **{65 + i: f"LIVING_ROOM_SCENE5_put_the_{what}" for i, what in enumerate((
        "red_mug_on_the_left_plate", "red_mug_on_the_right_plate", "white_mug_on_the_left_plate",
        "yellow_and_white_mug_on_the_right_plate"))},
    **{69 + i: f"LIVING_ROOM_SCENE6_put_the_{what}" for i, what in enumerate((
        "chocolate_pudding_to_the_left_of_the_plate", "chocolate_pudding_to_the_right_of_the_plate",
        "red_mug_on_the_plate", "white_mug_on_the_plate"))},
    74: "STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_left_compartment_of_the_caddy",
}  # not yet: the book into the front (73) or right (75) compartment (LIBERO-Long's book script failed 5 of 6 there)
_LIBERO_90 = tuple((i, name, re.sub(r"^[A-Z_]+SCENE\d+_", "", name).replace("_", " "))
                   for i, name in sorted(_LIBERO_90_IDS.items()))
# midas's suite key -> LIBERO's suite folder and its tasks: (LIBERO's task id, LIBERO's name, the instruction)
_SUITES = {"10": ("libero_10", tuple((i, *task) for i, task in enumerate(_LIBERO_10))),
           "object": ("libero_object", tuple((i, *task) for i, task in enumerate(_LIBERO_OBJECT))),
           "spatial": ("libero_spatial", tuple((i, *task) for i, task in enumerate(_LIBERO_SPATIAL))),
           "90": ("libero_90", _LIBERO_90)}


@dataclass(frozen=True)
class LiberoTask:
    """A LIBERO task: midas's name, LIBERO's name and where its files are."""

    name: str
    instruction: str
    libero_name: str
    suite: str
    index: int
    """LIBERO's task id within ``suite``."""
    paraphrases: tuple[str, ...] = ()

    @property
    def bddl_file(self) -> str:
        """Relative to LIBERO's ``bddl_files`` folder."""
        return f"{self.suite}/{self.libero_name}.bddl"

    @property
    def init_states_file(self) -> str:
        """Relative to LIBERO's ``init_files`` folder: the 50 canonical initial states."""
        return f"{self.suite}/{self.libero_name}.pruned_init"


TASKS: dict[str, LiberoTask] = {
    f"libero-{key}-{i}": LiberoTask(f"libero-{key}-{i}", language, libero_name, suite, i)
    for key, (suite, tasks) in _SUITES.items() for i, libero_name, language in tasks
}
LIBERO_10 = tuple(name for name in TASKS if name.startswith("libero-10-"))
LIBERO_OBJECT = tuple(name for name in TASKS if name.startswith("libero-object-"))
LIBERO_SPATIAL = tuple(name for name in TASKS if name.startswith("libero-spatial-"))
LIBERO_90_LONG_SCENES = tuple(name for name in TASKS if name.startswith("libero-90-"))
SPLITS: dict[str, tuple[str, ...]] = {"LIBERO-10": LIBERO_10, "LIBERO-Object": LIBERO_OBJECT,
                                      "LIBERO-Spatial": LIBERO_SPATIAL, "LIBERO-90-Long-scenes": LIBERO_90_LONG_SCENES}
"""LIBERO's suites as midas names them (``--tasks LIBERO-10``)."""
TASK_WORDS = ("a LIBERO task (libero-10-0 to libero-10-9 for LIBERO-Long, libero-object-0 to -9, libero-spatial-0 to"
              " -9, the scripted libero-90-<i> of split LIBERO-90-Long-scenes, or a task's LIBERO name)")
_BY_LIBERO_NAME = {task.libero_name.lower(): task for task in TASKS.values()}


def get_task(name: str) -> LiberoTask:
    """The LIBERO task called ``name`` (``libero-10-3`` or LIBERO's name), or say which names exist."""
    key = name.strip()
    task = TASKS.get(key.lower()) or _BY_LIBERO_NAME.get(key.lower().removesuffix(".bddl"))
    if task is not None:
        return task
    close = difflib.get_close_matches(key, list(TASKS) + [t.libero_name for t in TASKS.values()], n=2, cutoff=0.6)
    hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
    raise MidasError(f"Unknown LIBERO task {name!r}: expected libero-10-0 to libero-10-9 (LIBERO-Long),"
                     f" libero-object-0 to -9, libero-spatial-0 to -9, the scripted LIBERO-90 tasks"
                     f" ({', '.join(LIBERO_90_LONG_SCENES)}; LIBERO's task order) or a task's LIBERO name{hint}.")


@dataclass(frozen=True)
class InitStateReset:
    """Episodes start from the task's canonical init states: drawn uniformly by the env's seed, or always ``index``."""

    index: int | None = None

    def sample_index(self, rng: np.random.Generator) -> int:
        return int(rng.integers(NUM_INIT_STATES)) if self.index is None else self.index

    def describe(self) -> dict[str, Any]:
        return {"kind": "full"} if self.index is None else {"kind": "fixed", "init_state": self.index}


def parse_reset(spec: str, task: str | None = None) -> InitStateReset:
    """``full`` (a canonical init state drawn by the seed) or ``fixed[:I]`` (init state I, 0-49) for a LIBERO task."""
    kind, _, arg = spec.strip().partition(":")
    if kind == "full" and not arg:
        return InitStateReset()
    if kind == "fixed":
        if not arg:
            return InitStateReset(0)
        if arg.isdigit() and int(arg) < NUM_INIT_STATES:
            return InitStateReset(int(arg))
    raise MidasError(f"Reset {spec!r} is not a LIBERO reset: expected 'full' (one of the {NUM_INIT_STATES} canonical"
                     f" init states, drawn by the seed) or 'fixed:I' with I from 0 to {NUM_INIT_STATES - 1}.")
