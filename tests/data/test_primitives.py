"""Primitive analysis (Move-to-Anything, App. B.1, Tab. 7): clause splitting, the rule classifier on hand-labelled
clauses, the chat classifier against a scripted server, and `navmem primitives` on the fixture."""

from __future__ import annotations

import gzip
import json
import re
from pathlib import Path

import pytest
from chat_server import ChatServer, Fail

from navmem.cli.main import main
from navmem.data.pipelines.primitive_stats import (
    CHAT_SYSTEM_PROMPT,
    ChatPrimitiveClassifier,
    analyse_instructions,
    parse_chat_labels,
)
from navmem.data.pipelines.primitives import Primitive, classify_clause, split_clauses
from navmem.errors import NavmemError

M, S, D, R = Primitive.MOVE, Primitive.SITUATION, Primitive.CHANGE_DIRECTION, Primitive.CHANGE_REGION
FIXTURE = Path(__file__).parent / "fixtures" / "r2r_tiny.json.gz"

# Hand-labelled by Move-to-Anything's definitions (App. B.1), written for this test; not derived from the rules.
LABELLED_CLAUSES: list[tuple[str, Primitive]] = [
    # move: displacement within a region
    ("walk straight ahead", M),
    ("go past the kitchen", M),
    ("continue down the hallway", M),
    ("walk along the corridor", M),
    ("walk to the end of the hall", M),
    ("go to the couch", M),
    ("walk forward two steps", M),
    ("head towards the dining table", M),
    ("walk across the living room", M),
    ("approach the bed", M),
    ("keep going straight", M),
    ("walk around the table", M),
    ("walk to the bedroom door", M),
    ("walk past the bathroom", M),
    ("walk all the way down, past the stairs", M),
    ("walk up to the stairs", M),
    ("walk between the couches", M),
    # situation: descriptions and holding still
    ("you will see a mirror on your left", S),
    ("there is a sofa in front of you", S),
    ("stop at the top of the stairs", S),
    ("wait by the sink", S),
    ("stand next to the fireplace", S),
    ("the kitchen is to your right", S),
    ("this is your destination", S),
    ("wait in the doorway of the dining room", S),  # Move-to-Anything's own example
    # change direction
    ("turn left", D),
    ("make a sharp right", D),
    ("turn around", D),
    ("face the window", D),
    ("bear right at the fork", D),
    ("take a left at the end of the hallway", D),
    ("go right", D),
    ("rotate 90 degrees to your left", D),
    ("veer left toward the kitchen island", D),
    ("turn right at the bedroom door", D),
    ("take the second right", D),
    ("hang a sharp left at the sofa", D),
    # change region: rooms and floors
    ("walk towards the bathroom", R),  # Move-to-Anything's own example
    ("enter the bedroom", R),
    ("exit the kitchen", R),
    ("go up the stairs", R),
    ("go downstairs", R),
    ("walk through the doorway", R),
    ("go into the closet", R),
    ("walk out of the room", R),
    ("leave the office through the door", R),
    ("go outside", R),
    ("climb the staircase", R),
    ("turn left into the laundry room", R),
    ("step onto the balcony", R),
    ("go out the front door", R),
    ("go up the three steps on the left", R),
    ("walk into the room with the piano", R),
    ("take the stairs down", R),
]

# Clause labels of the fixture's instructions, in file order (hand-labelled; the Hindi one has no English clause).
FIXTURE_LABELS: list[list[Primitive]] = [
    [M, D, R, S],
    [R, D, M, R, S],
    [R, D, S, M, S],
    [D, R, R, S],
    [M, R, S],
    [S, M, M],
    [R, R, D, S],
    [M, D, S, S],
    [S, D, R, S],
    [],
]


def test_enough_hand_labels_of_every_primitive():
    assert len(LABELLED_CLAUSES) >= 30
    assert {label for _, label in LABELLED_CLAUSES} == set(Primitive)


@pytest.mark.parametrize("clause,label", LABELLED_CLAUSES, ids=[c for c, _ in LABELLED_CLAUSES])
def test_rule_classifier_on_hand_labelled_clauses(clause, label):
    assert classify_clause(clause) == label
    assert classify_clause(clause.capitalize() + ".") == label  # case and punctuation do not matter


@pytest.mark.parametrize(
    "text,clauses",
    [
        ("Walk past the table and chairs and turn left.", ["Walk past the table and chairs", "turn left"]),
        ("Exit the bedroom, turn right and then walk down the hall.", ["Exit the bedroom", "turn right", "walk down the hall"]),
        ("At the top, turn left. You will see a bed.", ["At the top, turn left", "You will see a bed"]),
        ("Walk straight until you reach the kitchen", ["Walk straight", "until you reach the kitchen"]),
        ("Stop before the door; wait there!", ["Stop before the door", "wait there"]),
        ("Head down the hall, past the bathroom, and stop.", ["Head down the hall, past the bathroom", "stop"]),
        ("When you reach the end of the hall, make a left", ["When you reach the end of the hall", "make a left"]),
        ("With the bed behind you, go out the door.", ["With the bed behind you, go out the door"]),
        ("   ", []),
    ],
)
def test_split_clauses(text, clauses):
    assert split_clauses(text) == clauses


def test_analysis_counts_clauses_and_instructions():
    texts = ["Turn left and walk into the kitchen. Stop.", "Turn right. Turn left again.", "You see a chair."]
    stats = analyse_instructions(texts)
    assert stats.instructions == 3 and stats.total_clauses == 6
    assert stats.clauses == {D: 3, R: 1, S: 2}
    # "containing" counts each instruction once per primitive it holds.
    assert stats.containing == {D: 2, R: 1, S: 2}


def test_parse_chat_labels():
    assert parse_chat_labels("1: move\n2: Change Region\n3. situation", 3) == [M, R, S]
    assert parse_chat_labels("Sure!\n1) change direction\n2 - move\nDone.", 2) == [D, M]
    assert parse_chat_labels("1: move", 2) is None  # a clause missing
    assert parse_chat_labels("1: move\n1: situation", 1) is None  # a clause twice
    assert parse_chat_labels("1: move\n2: teleport", 2) is None  # an unknown label


def test_chat_classifier_falls_back_on_malformed_replies():
    sent: list[list[dict]] = []
    replies = iter(["1: situation\n2: situation", "no idea"])

    def complete(messages: list[dict]) -> str:
        sent.append(messages)
        return next(replies)

    classifier = ChatPrimitiveClassifier(complete)
    stats = analyse_instructions(["Turn left and walk into the kitchen.", "Go up the stairs and turn right."], classifier)
    assert stats.clauses == {S: 2, R: 1, D: 1}  # chat labels for the first, the rules' for the second
    assert stats.notes["chat reply malformed, rules used"] == 1
    assert sent[0][0] == {"role": "system", "content": CHAT_SYSTEM_PROMPT}
    assert "1. Turn left\n2. walk into the kitchen" in sent[0][1]["content"]


def test_chat_classifier_gives_up_on_a_dead_endpoint():
    def complete(messages: list[dict]) -> str:
        raise ConnectionError("refused")

    classifier = ChatPrimitiveClassifier(complete, max_consecutive_failures=2)
    assert classifier(["turn left"]) == [D]  # the first failure falls back
    with pytest.raises(NavmemError, match="failed 2 times in a row"):
        classifier(["turn left"])


# ----------------------------------------------------------------------------------- CLI
def _table_rows(out: str) -> dict[str, list[str]]:
    rows = {}
    for line in out.splitlines():
        for p in Primitive:
            if line.startswith(p.value + " "):
                rows[p.value] = line[len(p.value) :].split()
    return rows


def test_cli_prints_table7_matching_hand_labels(capsys):
    assert main(["primitives", str(FIXTURE)]) == 0
    out = capsys.readouterr().out
    rows = _table_rows(out)
    total = sum(len(x) for x in FIXTURE_LABELS)
    assert f"{len(FIXTURE_LABELS)} instructions, {total} clauses" in out
    for p in Primitive:
        clauses = sum(x.count(p) for x in FIXTURE_LABELS)
        containing = sum(p in x for x in FIXTURE_LABELS)
        assert rows[p.value][0] == str(clauses)
        assert rows[p.value][1] == f"{100 * clauses / total:.1f}%"
        assert rows[p.value][2] == str(containing)


def test_cli_json_and_language_filter(capsys):
    assert main(["primitives", str(FIXTURE), "--language", "en", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["instructions"] == len(FIXTURE_LABELS) - 1  # the hi-IN instruction is dropped
    assert report["per_primitive"]["change region"]["clauses"] == sum(x.count(R) for x in FIXTURE_LABELS)


def test_cli_with_a_chat_model(capsys, tmp_path):
    def reply(body: dict) -> str:
        n = body["messages"][1]["content"].count("\n") - 1  # the numbered clause lines
        return "\n".join(f"{i}: move" for i in range(1, n + 1))

    with ChatServer(default=reply) as server:
        argv = ["primitives", str(FIXTURE), "--chat-base-url", server.url, "--chat-model", "m", "--json",
                "--chat-cache", str(tmp_path / "cache")]
        assert main(argv) == 0
        report = json.loads(capsys.readouterr().out)
        asked = len(server.requests)
        assert main(argv) == 0  # the rerun is answered from the cache
        assert len(server.requests) == asked
    total = sum(len(x) for x in FIXTURE_LABELS)
    assert report["per_primitive"]["move"]["clauses"] == total
    assert asked == sum(1 for x in FIXTURE_LABELS if x)  # one request per instruction with clauses
    assert report["notes"]["clauses labelled by the chat model"] == total


def test_cli_chat_http_error_falls_back_then_reports(capsys):
    with ChatServer(script=[Fail(400)], default="1: move") as server:
        assert main(["primitives", str(FIXTURE), "--chat-base-url", server.url, "--chat-model", "m", "--limit", "1",
                     "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["notes"] == {"chat call failed, rules used": 1}
    assert report["per_primitive"]["change direction"]["clauses"] == 1  # the rules labelled instruction 1


def _write(path: Path, payload: object, compress: bool = True) -> Path:
    data = json.dumps(payload).encode()
    path.write_bytes(gzip.compress(data) if compress else data)
    return path


@pytest.mark.parametrize(
    "payload,match",
    [
        ([1, 2], "expected the VLN-CE layout"),
        ({"instructions": []}, "expected the VLN-CE layout"),
        ({"episodes": [{"instruction": {"text": "go"}}]}, r"episodes\[0\].instruction.instruction_text"),
        ({"episodes": [{"instruction": "go left"}]}, r"episodes\[0\].instruction.instruction_text"),
        ({"episodes": []}, "no instructions"),
    ],
)
def test_cli_wrong_layout_is_one_line_error(tmp_path, capsys, payload, match):
    path = _write(tmp_path / "bad.json.gz", payload)
    assert main(["primitives", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err
    assert re.search(match, err)


def test_cli_missing_and_corrupt_files(tmp_path, capsys):
    assert main(["primitives", str(tmp_path / "nope.json.gz")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "trunc.json.gz"
    bad.write_bytes(gzip.compress(b'{"episodes": [')[:-6])
    assert main(["primitives", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "not a VLN-CE json.gz file" in err and err.count("\n") == 1
    plain = _write(tmp_path / "plain.json", {"episodes": [{"instruction": {"instruction_text": "Turn left."}}]}, False)
    assert main(["primitives", str(plain), "--json"]) == 0  # plain JSON reads too
    assert json.loads(capsys.readouterr().out)["per_primitive"]["change direction"]["clauses"] == 1
