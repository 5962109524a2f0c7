"""Annotation prompts for the five UMI-VQA subsets (our wording; requirements from paper App. B).

Each subset is a :class:`SubsetSpec` -- the counts, prefixes, word limits and answer kind that
both the prompt text and the answer validator (:mod:`vista_core.vqa.clean`) are derived from, so
the two can never disagree. ``PROMPT_VERSION`` changes whenever any template or limit changes
(it is part of every ledger key and shard row).

Word limits are strict upper bounds (``< limit`` words, words split on whitespace). Spatial terms
(left/right, up/down, front/back, near/far) refer to the 3-D scene seen in the image: front/back
is depth from the camera, never image height. The task text is only a weak hint: it may be noisy
or missing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

PROMPT_VERSION = "umi-vqa-prompts/1"

SUBSETS = ("captioning", "scene_state", "object_grounding", "interaction_grounding", "spatial_reasoning")


@dataclass(frozen=True)
class SubsetSpec:
    """What one subset asks for. ``answer_kind``: ``caption`` (plain text), ``text`` (QA list with
    text answers), ``bbox`` (answers ``[{"bbox_2d": [x1, y1, x2, y2], "label": str}, ...]``) or
    ``point`` (answers ``[{"point_2d": [x, y]}, ...]``)."""

    name: str
    answer_kind: str
    n_qa: int
    type_counts: tuple[tuple[str, int], ...] = ()
    question_prefixes: tuple[str, ...] = ()
    question_max_words: int | None = None
    answer_max_words: int | None = None
    caption_question: str = ""
    extra: dict[str, str] = field(default_factory=dict)


SPECS: dict[str, SubsetSpec] = {
    "captioning": SubsetSpec("captioning", "caption", 1, answer_max_words=80,
                             caption_question="Describe the scene in this wrist-camera image."),
    "scene_state": SubsetSpec("scene_state", "text", 4,
                              type_counts=(("visible objects or gripper state", 1), ("how to do the task or what hinders it", 1),
                                           ("safety or manipulation constraints", 1), ("counterfactual adaptation", 1)),
                              question_max_words=50, answer_max_words=100),
    "object_grounding": SubsetSpec("object_grounding", "bbox", 10,
                                   type_counts=(("direct localization by name", 5), ("by spatial relation, target unnamed", 3),
                                                ("by task context, target unnamed", 2)),
                                   question_prefixes=("Detect",)),
    "interaction_grounding": SubsetSpec("interaction_grounding", "point", 10,
                                        type_counts=(("functional interaction point", 2), ("physical contact or placement point", 2),
                                                     ("spatial extreme point", 2), ("point between two objects", 2),
                                                     ("point on a named surface or part", 2)),
                                        question_prefixes=("Which point", "If")),
    "spatial_reasoning": SubsetSpec("spatial_reasoning", "text", 8,
                                    type_counts=(("4 categories chosen from the list", 2),),
                                    question_max_words=50, answer_max_words=150),
}

_SPATIAL_TERMS = ("Read left/right, up/down, front/back and near/far in the 3-D scene the image shows: "
                  "front/back means closer to or farther from the camera, not higher or lower in the picture.")
_HINT = ("The operator's task description is \"{task}\". It was typed by a person and may be wrong, incomplete "
         "or empty: use it only as a hint and trust the image.")
_JSON_ONLY = "Reply with a JSON array and nothing else: no prose, no markdown fences."

_TEMPLATES = {
    "captioning": """You look at one frame from a fisheye camera mounted on a robot gripper's wrist.
Write one caption of fewer than 80 words that describes what the frame shows right now.
- Describe a still scene: no motion, no actions in progress.
- Mention only what lies on the table or in the manipulation workspace (objects, where the gripper is relative to them); leave out walls, lighting and the camera itself.
- {spatial}
{hint}
Reply with the caption text only.""",
    "scene_state": """You look at one frame from a fisheye camera on a robot gripper's wrist.
{hint}
Write exactly 4 natural, open-ended question-answer pairs about the state of this scene for manipulation, one of each kind:
1. what objects are visible, or what state or position the gripper is in;
2. how the task could be carried out from here, or what obstacle or difficulty stands in the way;
3. a safety concern or manipulation constraint that matters here;
4. a counterfactual: if something changed (the surroundings, an object, the goal, the robot), how would the motion have to change?
Answer exactly what is asked and nothing more: no background, no general advice, no next steps, no "additionally"/"furthermore"/"also note". A question about distance gets an answer about distance only.
{spatial}
Questions must have fewer than 50 words, answers fewer than 100 words.
{json_only} Format: [{{"Question": "...", "Answer": "..."}}, ...] with exactly 4 elements.""",
    "object_grounding": """You look at one frame from a fisheye camera on a robot gripper's wrist. Image size: {width}x{height} pixels.
{hint}
Write exactly 10 visual-grounding question-answer pairs:
- 5 that name the target directly (e.g. "Detect the <object> in the image.");
- 3 that pick the target by its spatial relation to other objects without naming it (e.g. "Detect the object lying between <A> and <B>.");
- 2 that pick the target by its role in the task without naming it (e.g. "Detect what the gripper must pick up next.").
Every question starts with the word "Detect"; vary the wording. Include both questions with a single target and questions with several targets.
{spatial}
Each answer is a list of boxes with a short label and nothing else (no reasoning): [{{"bbox_2d": [x1, y1, x2, y2], "label": "..."}}] with x1 < x2, y1 < y2, {coords}.
{json_only} Format: [{{"Question": "Detect ...", "Answer": [{{"bbox_2d": [x1, y1, x2, y2], "label": "..."}}]}}, ...] with exactly 10 elements.""",
    "interaction_grounding": """You look at one frame from a fisheye camera on a robot gripper's wrist. Image size: {width}x{height} pixels.
{hint}
Write exactly 10 point-grounding question-answer pairs, 2 of each kind:
1. a point on a functional part suited to an action (grasp, push, pull, press, balance);
2. the point where the gripper would first touch an object, or where an item would land or rest on a target;
3. a spatial extreme: highest, lowest, closest, farthest, leftmost or rightmost point of what is visible;
4. a point lying between two visible objects, or at the middle of a spatial relation;
5. a point on a named surface or part (handle, rim, edge, tip, base, corner, centre).
Every question starts with "Which point" or with "If"; vary objects, viewpoints and wording instead of copying these descriptions. Include both single-point and multi-point answers (e.g. symmetric parts).
{spatial}
Each answer is a list of points and nothing else: [{{"point_2d": [x, y]}}], {coords}.
{json_only} Format: [{{"Question": "Which point ...", "Answer": [{{"point_2d": [x, y]}}]}}, ...] with exactly 10 elements.""",
    "spatial_reasoning": """You look at one frame from a fisheye camera on a robot gripper's wrist.
{hint}
Choose 4 of these categories and write exactly 2 question-answer pairs for each (8 in total, no more, no less):
object counting; relative position of two objects; distance between objects; orientation of an object relative to the gripper; which object is closer or farther from the camera; shape or size of an object; arrangement of the workspace; which objects the robot can reach; constraints for avoiding collisions on the way to an object; vertical or horizontal relations between objects.
Each question must need the image to answer and involve physical reasoning that matters for manipulation (gravity, friction, stability, grasp safety, reachability, collisions); questions answerable from general knowledge are not allowed. Keep questions short, colloquial and varied; prefer several different objects over one.
Answer exactly what is asked and nothing more: no background, no general advice, no next steps, no "additionally"/"furthermore"/"also note".
{spatial}
Questions must have fewer than 50 words, answers fewer than 150 words.
{json_only} Format: [{{"Question": "...", "Answer": "..."}}, ...] with exactly 8 elements.""",
}

COORDINATE_TEXT = {
    "absolute": "coordinates in pixels of this image (0 <= x <= {width}, 0 <= y <= {height})",
    "relative1000": "coordinates normalized to 0-1000 on both axes (0,0 top-left, 1000,1000 bottom-right)",
}


def render_prompt(subset: str, task: str, width: int, height: int, coords: str = "absolute") -> str:
    """The annotation prompt for ``subset`` on a ``width x height`` image with ``task`` as a hint."""
    if subset not in _TEMPLATES:
        raise ValueError(f"unknown subset '{subset}' (known: {', '.join(SUBSETS)})")
    if coords not in COORDINATE_TEXT:
        raise ValueError(f"unknown coordinate convention '{coords}' (known: {', '.join(COORDINATE_TEXT)})")
    hint = _HINT.format(task=(task or "").strip().replace('"', "'"))
    return _TEMPLATES[subset].format(hint=hint, spatial=_SPATIAL_TERMS, json_only=_JSON_ONLY, width=width, height=height,
                                     coords=COORDINATE_TEXT[coords].format(width=width, height=height))
