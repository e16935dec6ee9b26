"""The task file format: parsed data model and the JSON Schema editors use.

A task is a list of steps. A step runs one skill with the parameters of a taught instance
(``use``) overridden by ``with``; a block repeats its steps a number of times or until a condition
holds. ``on_failure`` says what to do when a step fails: retry N times waiting S seconds between
tries, then call the operator, skip the step or abort the task. Example::

    task: pick_and_place
    taught: ../../taught          # folder of taught instances, relative to this file
    on_failure: call_operator     # default for every step
    steps:
      - skill: move_to
        use: home
      - id: cycle
        repeat: 3                 # or {until: {held: false}, max: 20}
        steps:
          - skill: pick
            use: pick_part
            on_failure: {retry: 2, wait: 0.5, then: call_operator}
          - skill: place
            use: place_part
            with: {approach: 0.05}

Why a hand-written JSON Schema rather than pydantic's: the step's ``with:`` is typed by the
*skill's* own parameter model, so the schema has one branch per registered skill (editors then
complete and check parameters per skill).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

THEN_ACTIONS = ("abort", "skip", "call_operator")
UNTIL_KINDS = ("held", "fact", "step_failed", "step_succeeded", "operator")
STEP_KEYS = ("id", "skill", "use", "with", "on_failure", "description")
BLOCK_KEYS = ("id", "repeat", "steps", "description")
TASK_KEYS = ("task", "description", "taught", "cell", "on_failure", "steps", "schema_version")
TASK_SCHEMA_VERSION = 1


@dataclass
class OnFailure:
    retry: int = 0
    wait: float = 0.0
    then: str = "abort"

    def to_dict(self) -> dict[str, Any]:
        return {"retry": self.retry, "wait": self.wait, "then": self.then}


@dataclass
class Until:
    kind: str  # one of UNTIL_KINDS
    value: Any


@dataclass
class Step:
    id: str
    skill: str
    use: str | None
    with_: dict[str, Any]
    on_failure: OnFailure
    line: int | None = None
    col: int | None = None
    description: str = ""
    skill_cls: Any = None  # resolved by the loader
    params: Any = None  # validated pydantic params (taught + with)
    record: Any = None  # the TaughtRecord used, if any


@dataclass
class Block:
    id: str
    steps: list["Step | Block"]
    count: int | None = None  # repeat N times
    until: Until | None = None  # or until a condition (checked after each iteration)
    max: int = 1000  # cap on until-loops
    line: int | None = None
    col: int | None = None
    description: str = ""

    @property
    def iterations_cap(self) -> int:
        return self.count if self.count is not None else self.max


@dataclass
class Task:
    name: str
    path: Path
    steps: list[Step | Block]
    description: str = ""
    taught_dir: Path | None = None
    cell: str | None = None
    on_failure: OnFailure = field(default_factory=OnFailure)
    sha256: str = ""

    def leaf_steps(self) -> list[Step]:
        out: list[Step] = []

        def walk(items: list[Step | Block]) -> None:
            for s in items:
                if isinstance(s, Block):
                    walk(s.steps)
                else:
                    out.append(s)

        walk(self.steps)
        return out


# --------------------------------------------------------------------------- JSON schema
def _on_failure_schema() -> dict[str, Any]:
    return {"oneOf": [
        {"type": "string", "enum": [*THEN_ACTIONS, "retry"],
         "description": "what to do when the step fails ('retry' = once, then abort)"},
        {"type": "object", "additionalProperties": False, "properties": {
            "retry": {"type": "integer", "minimum": 0, "description": "retries before 'then'"},
            "wait": {"type": "number", "minimum": 0, "description": "seconds between retries"},
            "then": {"type": "string", "enum": list(THEN_ACTIONS)}}},
    ]}


def _until_schema() -> dict[str, Any]:
    return {"type": "object", "minProperties": 1, "maxProperties": 1,
            "additionalProperties": False, "properties": {
                "held": {"type": ["boolean", "string"],
                         "description": "true/false, or the name of the held object"},
                "fact": {"type": "object", "description": "world-model facts all equal to these"},
                "step_failed": {"type": "string", "description": "a step id that just failed"},
                "step_succeeded": {"type": "string"},
                "operator": {"type": "string", "description": "ask the operator (yes = stop)"}}}


def task_json_schema(skills: dict[str, Any] | None = None) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of a task file; ``skills`` name -> Skill class."""
    defs: dict[str, Any] = {"on_failure": _on_failure_schema(), "until": _until_schema()}
    step_variants = []
    for name, cls in sorted((skills or {}).items()):
        ps = cls.params_schema()
        sub_defs = ps.pop("$defs", {})
        for k, v in sub_defs.items():
            defs[f"{name}__{k}"] = v
        ps = _rewrite_refs(ps, name)
        ps.pop("required", None)  # taught instances provide the rest
        ps["description"] = f"overrides of the parameters of '{name}'"
        defs[f"with_{name}"] = ps
        step_variants.append({"if": {"properties": {"skill": {"const": name}},
                                     "required": ["skill"]},
                              "then": {"properties": {"with": {"$ref": f"#/$defs/with_{name}"}}}})
    skill_prop: dict[str, Any] = {"type": "string", "description": "skill name (aimm skills)"}
    if skills:
        skill_prop["enum"] = sorted(skills)
    defs["step"] = {
        "type": "object", "additionalProperties": False, "required": ["skill"],
        "properties": {
            "id": {"type": "string", "description": "unique step id (log, resume, until)"},
            "skill": skill_prop,
            "use": {"type": "string", "description": "taught instance name (aimm taught list)"},
            "with": {"type": "object", "description": "parameter overrides"},
            "on_failure": {"$ref": "#/$defs/on_failure"},
            "description": {"type": "string"}},
        "allOf": step_variants}
    defs["block"] = {
        "type": "object", "additionalProperties": False, "required": ["repeat", "steps"],
        "properties": {
            "id": {"type": "string"},
            "repeat": {"oneOf": [
                {"type": "integer", "minimum": 1},
                {"type": "object", "additionalProperties": False, "required": ["until"],
                 "properties": {"until": {"$ref": "#/$defs/until"},
                                "max": {"type": "integer", "minimum": 1}}}]},
            "steps": {"$ref": "#/$defs/steps"},
            "description": {"type": "string"}}}
    defs["steps"] = {"type": "array", "minItems": 1, "items": {"oneOf": [
        {"$ref": "#/$defs/step"}, {"$ref": "#/$defs/block"}]}}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://aimm.dev/schemas/task.json",
        "title": "AIMM task",
        "type": "object", "additionalProperties": False, "required": ["steps"],
        "properties": {
            "schema_version": {"const": TASK_SCHEMA_VERSION},
            "task": {"type": "string", "description": "task name (default: file name)"},
            "description": {"type": "string"},
            "taught": {"type": "string", "description": "taught-instance folder, relative to "
                                                        "this file"},
            "cell": {"type": "string", "description": "cell file, relative to this file"},
            "on_failure": {"$ref": "#/$defs/on_failure"},
            "steps": {"$ref": "#/$defs/steps"}},
        "$defs": defs}


def _rewrite_refs(obj: Any, prefix: str) -> Any:
    if isinstance(obj, dict):
        return {k: (f"#/$defs/{prefix}__{v.rsplit('/', 1)[-1]}" if k == "$ref"
                    and isinstance(v, str) and v.startswith("#/$defs/") else _rewrite_refs(v, prefix))
                for k, v in obj.items()}
    if isinstance(obj, list):
        return [_rewrite_refs(v, prefix) for v in obj]
    return obj
