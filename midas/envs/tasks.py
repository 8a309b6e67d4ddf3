"""The 50 Meta-World v3 tasks: names, natural-language instructions and the benchmark splits.

Task names are Meta-World's without the version suffix (``door-lock`` for ``door-lock-v3``). Each task has one
canonical instruction, used for training and evaluation, and at least two paraphrases for the language-perturbation tests.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from midas.errors import MidasError


@dataclass(frozen=True)
class TaskSpec:
    """A Meta-World task and the words that describe it."""

    name: str
    instruction: str
    paraphrases: tuple[str, ...]

    @property
    def metaworld_name(self) -> str:
        """The name Meta-World registers the task under (``door-lock-v3``)."""
        return f"{self.name}-v3"


# name -> (instruction, paraphrase, paraphrase)
_INSTRUCTIONS: dict[str, tuple[str, str, str]] = {
    "assembly": ("put the ring onto the peg", "slide the round nut over the peg", "assemble the ring on the post"),
    "basketball": ("dunk the ball into the basket", "put the ball through the hoop", "score the ball in the basket"),
    "bin-picking": ("move the block from one bin to the other", "pick the cube out of the bin and drop it in the other bin",
                    "transfer the block into the second bin"),
    "box-close": ("put the lid on the box", "close the box with its lid", "place the cover onto the box"),
    "button-press-topdown": ("press the button from the top", "push the button down from above",
                             "push down on the top of the button"),
    "button-press-topdown-wall": ("press the button from the top behind the wall", "reach over the wall and push the button down",
                                  "push the button down from above past the wall"),
    "button-press": ("press the button", "push the button in", "push the button forward"),
    "button-press-wall": ("press the button behind the wall", "reach past the wall and push the button",
                          "push the button that is behind the wall"),
    "coffee-button": ("press the button on the coffee machine", "push the coffee machine's button",
                      "start the coffee machine with its button"),
    "coffee-pull": ("pull the mug away from the coffee machine", "take the cup out from under the coffee machine",
                    "drag the mug out of the coffee machine"),
    "coffee-push": ("push the mug under the coffee machine", "slide the cup beneath the coffee machine",
                    "move the mug into the coffee machine"),
    "dial-turn": ("turn the dial", "rotate the knob", "twist the dial around"),
    "disassemble": ("take the ring off the peg", "pull the round nut off the post", "remove the ring from the peg"),
    "door-close": ("close the door", "shut the door", "push the door closed"),
    "door-lock": ("lock the door", "turn the door lock to locked", "rotate the lock down to lock the door"),
    "door-open": ("open the door", "pull the door open", "swing the door open"),
    "door-unlock": ("unlock the door", "turn the door lock to unlocked", "rotate the lock up to unlock the door"),
    "hand-insert": ("put the block into the hole", "insert the cube into the hole in the table",
                    "push the block down into the hole"),
    "drawer-close": ("close the drawer", "push the drawer shut", "slide the drawer closed"),
    "drawer-open": ("open the drawer", "pull the drawer out", "slide the drawer open"),
    "faucet-open": ("turn the faucet on", "open the tap", "rotate the faucet handle to open it"),
    "faucet-close": ("turn the faucet off", "close the tap", "rotate the faucet handle to close it"),
    "hammer": ("hammer the nail into the wall", "drive the nail in with the hammer", "use the hammer to knock the nail in"),
    "handle-press-side": ("press the handle down from the side", "push the side handle down",
                          "push down on the handle from the side"),
    "handle-press": ("press the handle down", "push the handle down", "push down on the handle"),
    "handle-pull-side": ("pull the handle up from the side", "lift the side handle up", "raise the handle from the side"),
    "handle-pull": ("pull the handle up", "lift the handle", "raise the handle up"),
    "lever-pull": ("pull the lever up", "lift the lever", "raise the lever"),
    "pick-place-wall": ("pick up the puck and place it at the goal behind the wall",
                        "lift the puck over the wall and put it on the target",
                        "move the puck past the wall to the goal"),
    "pick-out-of-hole": ("pick the peg out of the hole", "lift the peg out of the hole and move it to the goal",
                         "pull the peg up out of the hole"),
    "pick-place": ("pick up the puck and place it at the goal", "lift the puck and put it on the target",
                   "move the puck to the goal by picking it up"),
    "plate-slide": ("slide the plate into the goal", "push the plate forward into the net", "slide the plate to the target"),
    "plate-slide-side": ("slide the plate sideways into the goal", "push the plate to the side into the net",
                         "slide the plate across to the target"),
    "plate-slide-back": ("slide the plate back out of the goal", "pull the plate back from the net",
                         "slide the plate backwards to the target"),
    "plate-slide-back-side": ("slide the plate back sideways out of the goal", "pull the plate sideways out of the net",
                              "slide the plate back across to the target"),
    "peg-insert-side": ("insert the peg into the hole from the side", "push the peg sideways into the box",
                        "slide the peg into the side hole"),
    "peg-unplug-side": ("unplug the peg from the side", "pull the peg out of the side hole", "remove the peg sideways"),
    "soccer": ("kick the ball into the goal", "push the soccer ball into the net", "score the ball in the goal"),
    "stick-push": ("use the stick to push the thermos to the goal", "grab the stick and push the bottle to the target",
                   "push the thermos with the stick"),
    "stick-pull": ("use the stick to pull the thermos to the goal", "grab the stick and pull the bottle to the target",
                   "pull the thermos with the stick"),
    "push": ("push the puck to the goal", "slide the puck to the target", "shove the puck onto the goal"),
    "push-wall": ("push the puck around the wall to the goal", "slide the puck past the wall to the target",
                  "shove the puck around the wall onto the goal"),
    "push-back": ("push the puck back to the goal", "slide the puck backwards to the target",
                  "pull the puck back onto the goal"),
    "reach": ("reach the goal position", "move the gripper to the target", "put the hand at the goal"),
    "reach-wall": ("reach the goal position behind the wall", "move the gripper past the wall to the target",
                   "put the hand at the goal beyond the wall"),
    "shelf-place": ("put the block on the shelf", "place the cube onto the shelf", "lift the block up onto the shelf"),
    "sweep-into": ("sweep the puck into the hole", "brush the puck into the hole", "push the puck into the hole"),
    "sweep": ("sweep the puck off the table", "brush the puck off the edge of the table",
              "push the puck off the side of the table"),
    "window-open": ("open the window", "slide the window open", "push the window open"),
    "window-close": ("close the window", "slide the window shut", "push the window closed"),
}

TASKS: dict[str, TaskSpec] = {
    name: TaskSpec(name, words[0], tuple(words[1:])) for name, words in _INSTRUCTIONS.items()
}

# Meta-World's benchmark splits (metaworld 3.1.1 env_dict), without the version suffix.
ML10_TEST = ("drawer-open", "door-close", "shelf-place", "sweep-into", "lever-pull")
ML10_TRAIN = ("reach", "push", "pick-place", "door-open", "drawer-close", "button-press-topdown", "peg-insert-side",
              "window-open", "sweep", "basketball")
ML45_TEST = ("bin-picking", "box-close", "hand-insert", "door-lock", "door-unlock")
ML45_TRAIN = tuple(name for name in TASKS if name not in ML45_TEST)
MT50 = tuple(TASKS)

SPLITS: dict[str, tuple[str, ...]] = {
    "MT50": MT50,
    "ML45-train": ML45_TRAIN,
    "ML45-test": ML45_TEST,
    "ML10-train": ML10_TRAIN,
    "ML10-test": ML10_TEST,
}


def get_task(name: str) -> TaskSpec:
    """Return the task called ``name`` (``door-lock`` or ``door-lock-v3``), or say which names are close."""
    key = name.strip()
    if key.endswith("-v3"):
        key = key[: -len("-v3")]
    if key in TASKS:
        return TASKS[key]
    close = difflib.get_close_matches(key, list(TASKS), n=3, cutoff=0.5)
    hint = f" Did you mean {', '.join(repr(c) for c in close)}?" if close else " Run `midas envs` to list them."
    raise MidasError(f"Unknown task {name!r}: expected one of the 50 Meta-World v3 task names.{hint}")


def resolve_tasks(spec: str) -> list[str]:
    """Turn a split name (``ML45-train``) or a comma-separated list of task names into task names."""
    if spec in SPLITS:
        return list(SPLITS[spec])
    names = [part for part in (p.strip() for p in spec.split(",")) if part]
    if not names:
        raise MidasError(f"Empty task list {spec!r}: expected a split ({', '.join(SPLITS)}) or comma-separated task names.")
    return [get_task(n).name for n in names]
