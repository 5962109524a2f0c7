"""Post-processing of annotator answers: parse, validate against the subset's spec, de-duplicate.

One annotator response (for one image x subset) is turned into accepted QA pairs; every rejection
is counted under exactly one reason. Two units:

- response-level reasons (``request_failed``, ``malformed_json``, ``not_a_list``, ``wrong_count``)
  reject a whole response -- the unit is one response;
- QA-level reasons reject one pair -- the unit is one QA pair. Rules are tried in this order and
  the first failing one is the reason: ``bad_schema``, ``empty_answer``, ``wrong_prefix``,
  ``question_too_long``, ``answer_too_long``, ``inverted_box``, ``box_out_of_image``,
  ``point_out_of_image``, ``pixel_coordinates`` (answers holding pixel coordinates on a converted
  perspective image), ``duplicate``, ``near_duplicate``.

Coordinates: the annotator's convention is ``absolute`` (pixels of the image sent) or
``relative1000`` (0-1000 on both axes, Qwen-VL style); accepted answers are stored in absolute
pixels of the stored image, rounded to 0.1 px. A box ``[x1, y1, x2, y2]`` must satisfy
``x1 < x2``, ``y1 < y2`` and lie in ``[0, W] x [0, H]``; a point must lie in ``[0, W] x [0, H]``.
Duplicates are judged within one image and subset: ``duplicate`` when the normalized question and
answer are equal to an earlier pair's, ``near_duplicate`` when the questions are at least
``near_ratio`` similar (difflib ratio on lower-cased, punctuation-free text) and so are the
answers: text by the same ratio, boxes by IoU >= ``near_ratio``, points within
``(1 - near_ratio) x 10%`` of the image diagonal.
"""

from __future__ import annotations

import difflib
import json
import re
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from vista_core.vqa.prompts import SPECS, SubsetSpec

RESPONSE_REASONS = ("request_failed", "malformed_json", "not_a_list", "wrong_count")
QA_REASONS = ("bad_schema", "empty_answer", "wrong_prefix", "question_too_long", "answer_too_long", "inverted_box",
              "box_out_of_image", "point_out_of_image", "pixel_coordinates", "duplicate", "near_duplicate")

_FENCE = re.compile(r"^\s*```(?:json|JSON)?\s*\n?(.*?)\n?\s*```\s*$", re.S)
_NUM = r"-?\d+(?:\.\d+)?"
_COORD_TEXT = re.compile(rf"(\(\s*{_NUM}\s*,\s*{_NUM}\s*\))|(\[\s*{_NUM}\s*,\s*{_NUM}\s*(?:,\s*{_NUM}\s*,\s*{_NUM}\s*)?\])|point_2d|bbox_2d")
_PUNCT = re.compile(r"[^\w\s]")


@dataclass(frozen=True)
class CleanConfig:
    coords: str = "absolute"  # the annotator's convention
    near_ratio: float = 0.9
    converted: bool = False  # the image was converted from a perspective source


@dataclass
class CleanResult:
    qa: list[dict[str, Any]] = field(default_factory=list)  # {"question", "answer", "qa_type"}
    dropped: Counter = field(default_factory=Counter)
    n_parsed: int = 0  # QA pairs that reached the QA-level rules


def words(text: str) -> int:
    return len(text.split())


def normalize_text(text: str) -> str:
    return " ".join(_PUNCT.sub(" ", text.lower()).split())


def holds_pixel_coordinates(answer: Any) -> bool:
    """True for box/point answers and for text that spells out coordinate tuples."""
    text = answer if isinstance(answer, str) else json.dumps(answer)
    return bool(_COORD_TEXT.search(text))


def parse_json(text: str) -> Any:
    """JSON from a model reply; a surrounding markdown code fence is tolerated. Raises ValueError."""
    m = _FENCE.match(text)
    return json.loads(m.group(1) if m else text)


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v == v and abs(v) != float("inf")


def _to_px(v: float, extent: int, coords: str) -> float:
    return round(float(v) * extent / 1000.0 if coords == "relative1000" else float(v), 1)


def _check_coords(spec: SubsetSpec, answer: Any, width: int, height: int, coords: str) -> tuple[str | None, Any]:
    """Validate a bbox/point answer; returns (reason or None, answer in absolute pixels)."""
    if not isinstance(answer, list) or not all(isinstance(a, dict) for a in answer):
        return "bad_schema", None
    if not answer:
        return "empty_answer", None
    out = []
    for item in answer:
        if spec.answer_kind == "bbox":
            box, label = item.get("bbox_2d"), item.get("label")
            if not (isinstance(box, list) and len(box) == 4 and all(_num(v) for v in box)) or not isinstance(label, str) or not label.strip():
                return "bad_schema", None
            x1, x2 = _to_px(box[0], width, coords), _to_px(box[2], width, coords)
            y1, y2 = _to_px(box[1], height, coords), _to_px(box[3], height, coords)
            if x1 >= x2 or y1 >= y2:
                return "inverted_box", None
            if x1 < 0 or y1 < 0 or x2 > width or y2 > height:
                return "box_out_of_image", None
            out.append({"bbox_2d": [x1, y1, x2, y2], "label": label.strip()})
        else:
            pt = item.get("point_2d")
            if not (isinstance(pt, list) and len(pt) == 2 and all(_num(v) for v in pt)):
                return "bad_schema", None
            x, y = _to_px(pt[0], width, coords), _to_px(pt[1], height, coords)
            if not (0 <= x <= width and 0 <= y <= height):
                return "point_out_of_image", None
            out.append({"point_2d": [x, y]})
    return None, out


def _check_pair(spec: SubsetSpec, pair: Any, width: int, height: int, cfg: CleanConfig) -> tuple[str | None, dict[str, Any] | None]:
    if not isinstance(pair, dict):
        return "bad_schema", None
    q = pair.get("Question", pair.get("question"))
    a = pair.get("Answer", pair.get("answer"))
    if not isinstance(q, str) or a is None:
        return "bad_schema", None
    q = q.strip()
    if not q or (isinstance(a, str) and not a.strip()):
        return "empty_answer", None
    if spec.question_prefixes and not q.startswith(spec.question_prefixes):
        return "wrong_prefix", None
    if spec.question_max_words is not None and words(q) >= spec.question_max_words:
        return "question_too_long", None
    if spec.answer_kind in ("text", "caption"):
        if not isinstance(a, str):
            return "bad_schema", None
        a = a.strip()
        if spec.answer_max_words is not None and words(a) >= spec.answer_max_words:
            return "answer_too_long", None
        if cfg.converted and holds_pixel_coordinates(a):
            return "pixel_coordinates", None
        return None, {"question": q, "answer": a}
    reason, coords = _check_coords(spec, a, width, height, cfg.coords)
    if reason:
        return reason, None
    if cfg.converted:
        return "pixel_coordinates", None
    return None, {"question": q, "answer": json.dumps(coords, separators=(", ", ": "))}


def _caption_pairs(text: str, spec: SubsetSpec) -> list[Any]:
    t = text.strip()
    if t.startswith(("[", "{", "```")):
        try:
            v = parse_json(t)
        except ValueError:
            raise ValueError("caption reply looks like JSON but does not parse") from None
        if isinstance(v, str):
            t = v
        elif isinstance(v, dict) and isinstance(v.get("caption"), str):
            t = v["caption"]
        else:
            raise ValueError("caption reply is JSON without a caption string")
    if len(t) >= 2 and t[0] == t[-1] == '"':
        t = t[1:-1]
    return [{"Question": spec.caption_question, "Answer": t}]


def clean_response(subset: str, text: str | None, width: int, height: int, cfg: CleanConfig = CleanConfig(),
                   seen: list[tuple[str, str, str]] | None = None) -> CleanResult:
    """Validate one reply (``None`` = the request failed). ``seen``: (normalized question,
    normalized answer, answer) already
    accepted for the same image and subset (for de-duplication across replies); updated in place."""
    spec = SPECS[subset]
    res = CleanResult()
    if text is None:
        res.dropped["request_failed"] += 1
        return res
    if spec.answer_kind == "caption":
        try:
            pairs = _caption_pairs(text, spec)
        except ValueError:
            res.dropped["malformed_json"] += 1
            return res
    else:
        try:
            pairs = parse_json(text)
        except ValueError:
            res.dropped["malformed_json"] += 1
            return res
        if not isinstance(pairs, list):
            res.dropped["not_a_list"] += 1
            return res
        if len(pairs) != spec.n_qa:
            res.dropped["wrong_count"] += 1
            return res
    seen = [] if seen is None else seen
    diag = (width ** 2 + height ** 2) ** 0.5
    for pair in pairs:
        res.n_parsed += 1
        reason, qa = _check_pair(spec, pair, width, height, cfg)
        if reason is None and qa is not None:
            nq, na = normalize_text(qa["question"]), normalize_text(qa["answer"])
            for sq, sa, raw in seen:
                if sq == nq and sa == na:
                    reason = "duplicate"
                    break
                if (difflib.SequenceMatcher(None, sq, nq).ratio() >= cfg.near_ratio
                        and _answers_close(spec, sa, na, raw, qa["answer"], cfg.near_ratio, diag)):
                    reason = "near_duplicate"
                    break
            if reason is None:
                seen.append((nq, na, qa["answer"]))
        if reason is not None:
            res.dropped[reason] += 1
        else:
            res.qa.append(qa)  # type: ignore[arg-type]
    return res


def _iou(a: list[float], b: list[float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _answers_close(spec: SubsetSpec, seen_norm: str, new_norm: str, seen_answer: str, new_answer: str, ratio: float, diag: float) -> bool:
    """Text answers: difflib ratio >= ``ratio``. Boxes: same count and pairwise IoU >= ``ratio``.
    Points: same count and each within ``(1 - ratio)`` x 10% of the image diagonal."""
    if spec.answer_kind in ("text", "caption"):
        return difflib.SequenceMatcher(None, seen_norm, new_norm).ratio() >= ratio
    a, b = json.loads(seen_answer), json.loads(new_answer)
    if len(a) != len(b):
        return False
    if spec.answer_kind == "bbox":
        return all(_iou(x["bbox_2d"], y["bbox_2d"]) >= ratio for x, y in zip(a, b))
    tol = (1.0 - ratio) * 0.1 * diag
    return all(((x["point_2d"][0] - y["point_2d"][0]) ** 2 + (x["point_2d"][1] - y["point_2d"][1]) ** 2) ** 0.5 <= tol
               for x, y in zip(a, b))
