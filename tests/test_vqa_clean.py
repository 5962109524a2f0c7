"""Answer post-processing: every rule with a violating and a passing answer."""

from __future__ import annotations

import json

import pytest

from vista_core.vqa.clean import CleanConfig, clean_response
from vista_core.vqa.prompts import SPECS, SUBSETS, render_prompt

W, H = 200, 100


def qa(q, a):
    return {"Question": q, "Answer": a}


NOUNS = ["red cup", "blue block", "green sponge", "yellow banana", "purple towel", "orange carrot", "steel spoon", "glass jar",
         "paper box", "rubber duck", "wooden bowl"]


def boxes(n=10, box=(10, 10, 50, 40), prefix="Detect"):
    return json.dumps([qa(f"{prefix} the {NOUNS[k]}.", [{"bbox_2d": list(box), "label": NOUNS[k]}]) for k in range(n)])


def points(n=10, pt=(20, 30), prefix="Which point"):
    return json.dumps([qa(f"{prefix} on the {NOUNS[k]} should be grasped?", [{"point_2d": [pt[0] + 9 * k, pt[1]]}]) for k in range(n)])


def texts(n, q_words=5, a_words=5):
    return json.dumps([qa(" ".join([NOUNS[k].split()[0]] * q_words) + "?", " ".join([NOUNS[k].split()[1]] * a_words)) for k in range(n)])


def run(subset, text, **kw):
    return clean_response(subset, text, W, H, CleanConfig(**kw))


def test_passing_answers_for_every_subset():
    assert len(run("object_grounding", boxes()).qa) == 10
    assert len(run("interaction_grounding", points()).qa) == 10
    assert len(run("scene_state", texts(4)).qa) == 4
    assert len(run("spatial_reasoning", texts(8)).qa) == 8
    r = run("captioning", "A red cup stands left of a blue block.")
    assert [q["answer"] for q in r.qa] == ["A red cup stands left of a blue block."]


def test_malformed_json_and_fences():
    assert run("scene_state", "[{'Question': 1,").dropped == {"malformed_json": 1}
    assert len(run("scene_state", "```json\n" + texts(4) + "\n```").qa) == 4  # a fenced reply is still JSON
    assert run("scene_state", json.dumps({"Question": "q", "Answer": "a"})).dropped == {"not_a_list": 1}
    assert run("captioning", '{"nope": 1').dropped == {"malformed_json": 1}


def test_request_failed():
    assert clean_response("scene_state", None, W, H).dropped == {"request_failed": 1}


@pytest.mark.parametrize("subset,n", [("scene_state", 4), ("spatial_reasoning", 8), ("object_grounding", 10), ("interaction_grounding", 10)])
def test_wrong_counts(subset, n):
    make = {"object_grounding": boxes, "interaction_grounding": points}.get(subset, texts)
    assert run(subset, make(n - 1)).dropped == {"wrong_count": 1}
    assert run(subset, make(n + 1)).dropped == {"wrong_count": 1}
    assert len(run(subset, make(n)).qa) == n


def test_wrong_prefix():
    assert run("object_grounding", boxes(prefix="Find")).dropped == {"wrong_prefix": 10}
    assert run("interaction_grounding", points(prefix="Where")).dropped == {"wrong_prefix": 10}
    assert len(run("interaction_grounding", points(prefix="If")).qa) == 10


def test_length_limits_are_strict():
    assert run("scene_state", texts(4, q_words=50)).dropped == {"question_too_long": 4}
    assert len(run("scene_state", texts(4, q_words=49)).qa) == 4
    assert run("scene_state", texts(4, a_words=100)).dropped == {"answer_too_long": 4}
    assert len(run("scene_state", texts(4, a_words=99)).qa) == 4
    assert run("spatial_reasoning", texts(8, a_words=150)).dropped == {"answer_too_long": 8}
    assert len(run("spatial_reasoning", texts(8, a_words=149)).qa) == 8
    assert run("captioning", " ".join(["w"] * 80)).dropped == {"answer_too_long": 1}
    assert len(run("captioning", " ".join(["w"] * 79)).qa) == 1


def test_boxes_inverted_and_out_of_image():
    assert run("object_grounding", boxes(box=(50, 10, 10, 40))).dropped == {"inverted_box": 10}
    assert run("object_grounding", boxes(box=(10, 40, 50, 40))).dropped == {"inverted_box": 10}
    assert run("object_grounding", boxes(box=(10, 10, 201, 40))).dropped == {"box_out_of_image": 10}
    assert run("object_grounding", boxes(box=(-1, 10, 20, 40))).dropped == {"box_out_of_image": 10}
    assert len(run("object_grounding", boxes(box=(0, 0, 200, 100))).qa) == 10


def test_points_outside_the_image():
    assert run("interaction_grounding", points(pt=(20, 101))).dropped == {"point_out_of_image": 10}
    assert run("interaction_grounding", points(pt=(20, -0.5))).dropped == {"point_out_of_image": 10}
    assert len(run("interaction_grounding", points(pt=(119, 100))).qa) == 10  # x up to 200 = W, y = H


def test_relative_1000_coordinates_are_converted_to_pixels():
    r = run("object_grounding", boxes(box=(100, 200, 500, 1000)), coords="relative1000")
    assert json.loads(r.qa[0]["answer"])[0]["bbox_2d"] == [20.0, 20.0, 100.0, 100.0]
    assert run("interaction_grounding", points(pt=(500, 1001)), coords="relative1000").dropped == {"point_out_of_image": 10}


def test_bad_schema():
    bad = json.dumps([qa(f"Detect thing {k}", [{"bbox_2d": [1, 2, 3], "label": "x"}]) for k in range(10)])
    assert run("object_grounding", bad).dropped == {"bad_schema": 10}
    nolabel = json.dumps([qa(f"Detect thing {k}", [{"bbox_2d": [1, 2, 3, 4]}]) for k in range(10)])
    assert run("object_grounding", nolabel).dropped == {"bad_schema": 10}
    empty = json.dumps([qa(f"Detect thing {k}", []) for k in range(10)])
    assert run("object_grounding", empty).dropped == {"empty_answer": 10}
    assert run("scene_state", json.dumps([{"Q": "a", "A": "b"}] * 4)).dropped == {"bad_schema": 4}


def test_pixel_coordinates_dropped_only_on_converted_images():
    assert run("object_grounding", boxes(), converted=True).dropped == {"pixel_coordinates": 10}
    with_coords = json.dumps([qa(f"Where is the {NOUNS[k]}?", f"At ({12 * k}, {30 + 9 * k}) near the {NOUNS[k + 4]}.") for k in range(4)])
    assert run("scene_state", with_coords, converted=True).dropped == {"pixel_coordinates": 4}
    assert len(run("scene_state", with_coords).qa) == 4
    assert len(run("scene_state", texts(4), converted=True).qa) == 4


def test_exact_and_near_duplicates():
    pairs = [qa("What is on the table?", "A red cup."), qa("What is on the table?", "A red cup."),
             qa("What is on the table ?", "A red cup"),  # same after normalization -> duplicate
             qa("What lies on the table?", "A red cup.")]  # near-duplicate
    r = run("scene_state", json.dumps(pairs))
    assert len(r.qa) == 1 and r.dropped == {"duplicate": 2, "near_duplicate": 1}
    distinct = [qa("What is on the table?", "A red cup."), qa("How far is the cup from the block?", "About 20 cm."),
                qa("Which object is closest?", "The block."), qa("If the cup fell, what would change?", "The path must avoid it.")]
    assert len(run("scene_state", json.dumps(distinct)).qa) == 4
    # duplicates across two replies for the same image are caught through `seen`
    seen: list = []
    clean_response("scene_state", json.dumps(distinct), W, H, seen=seen)
    assert clean_response("scene_state", json.dumps(distinct), W, H, seen=seen).dropped == {"duplicate": 4}


def test_near_duplicate_boxes_by_iou():
    near = [qa("Detect the red cup in the image.", [{"bbox_2d": [10, 10, 50, 40], "label": "red cup"}]),
            qa("Detect the red cup in this image.", [{"bbox_2d": [10, 10, 50, 41], "label": "red cup"}]),  # IoU 0.97
            qa("Detect the red cup in that image.", [{"bbox_2d": [60, 10, 90, 40], "label": "red cup"}])]  # other box: kept
    near += [qa(f"Detect the {NOUNS[k]}.", [{"bbox_2d": [1, 1, 5, 5], "label": NOUNS[k]}]) for k in range(3, 10)]
    r = run("object_grounding", json.dumps(near))
    assert r.dropped == {"near_duplicate": 1} and len(r.qa) == 9


def test_prompts_state_every_requirement():
    for s in SUBSETS:
        p = render_prompt(s, "fold the towel", 96, 96)
        assert "fold the towel" in p and "hint" in p
        assert "front/back" in p
    og = render_prompt("object_grounding", "t", 96, 96)
    assert '"Detect"' in og and "exactly 10" in og and "bbox_2d" in og and "5 that" in og and "3 that" in og and "2 that" in og
    ig = render_prompt("interaction_grounding", "t", 96, 96, coords="relative1000")
    assert '"Which point"' in ig and '"If"' in ig and "point_2d" in ig and "0-1000" in ig and "2 of each" in ig
    sr = render_prompt("spatial_reasoning", "t", 96, 96)
    assert "exactly 2" in sr and "8 in total" in sr and "fewer than 50 words" in sr and "fewer than 150 words" in sr
    ss = render_prompt("scene_state", "t", 96, 96)
    assert "exactly 4" in ss and "fewer than 100 words" in ss
    assert "fewer than 80 words" in render_prompt("captioning", "t", 96, 96)
    assert SPECS["object_grounding"].n_qa == sum(n for _, n in SPECS["object_grounding"].type_counts)
    assert SPECS["interaction_grounding"].n_qa == sum(n for _, n in SPECS["interaction_grounding"].type_counts)
