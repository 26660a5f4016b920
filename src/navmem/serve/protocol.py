"""The messages of `navmem serve`: pydantic models for every request and reply, strict and bounded.

Every request model forbids unknown fields, refuses NaN and infinities, and bounds every string,
list and number, so a malformed message is refused by validation (a 4xx naming the field) before
any of it reaches an agent. Frames travel inside JSON as base64 (`Image`): PNG, JPEG or raw
uint8 with its shape; depth as raw float32. `navmem.serve.frames` decodes them under the same
bounds. Nothing is ever unpickled.

An episode is opened with the task as the agent receives it (`navmem.agents.base.GoalSpec`: the
instruction, the sub-goals' instructions, radii and object categories, an image goal) and the
camera; goal positions are privileged and are never sent. Each step carries one frame, and for
agents that map (the compressed-memory navigator) the depth and the pose.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

# Bounds of what one message may hold. A camera side is bounded as `navmem eval --size` is.
MAX_SIDE = 2048
MAX_TEXT = 4096
MAX_GOALS = 64
MAX_ID = 256
# base64 of the largest raw float32 frame, 2048 x 2048 x 4 bytes, with room for the JSON around it
MAX_IMAGE_CHARS = 4 * (MAX_SIDE * MAX_SIDE * 4 + 2) // 3 + 4
MAX_BODY_BYTES = 2 * MAX_IMAGE_CHARS + 64 * 1024  # a step carries at most a frame and a depth image

Finite = Annotated[float, Field(allow_inf_nan=False)]
Coord = Annotated[float, Field(allow_inf_nan=False, ge=-1e6, le=1e6)]
Text = Annotated[str, Field(max_length=MAX_TEXT)]


class _Strict(BaseModel):
    """Unknown fields refused, NaN refused, no silent type coercion of strings into numbers."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class Image(_Strict):
    """One picture: `encoding` png / jpeg (decoded to RGB) or raw (`shape` and `dtype` given)."""

    encoding: Literal["png", "jpeg", "raw"]
    data: Annotated[str, Field(max_length=MAX_IMAGE_CHARS)]  # base64 (standard alphabet)
    shape: Annotated[list[Annotated[int, Field(ge=1, le=MAX_SIDE)]], Field(min_length=2, max_length=3)] | None = None
    dtype: Literal["uint8", "float32"] | None = None


class Camera(_Strict):
    """The robot's camera and body, as `navmem.sim.base.SimConfig` names them (the rest keep its defaults)."""

    width: Annotated[int, Field(ge=16, le=MAX_SIDE)]
    height: Annotated[int, Field(ge=16, le=MAX_SIDE)]
    hfov_deg: Annotated[float, Field(gt=0.0, lt=180.0, allow_inf_nan=False)] = 90.0
    camera_height: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 1.25
    forward_step: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 0.25
    turn_deg: Annotated[float, Field(gt=0.0, le=180.0, allow_inf_nan=False)] = 15.0
    agent_radius: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 0.18
    max_depth: Annotated[float, Field(gt=0.0, le=1000.0, allow_inf_nan=False)] = 10.0


class GoalIn(_Strict):
    """One sub-goal as the agent may know it: what it is told, how close counts, the object's category."""

    instruction: Text = ""
    radius: Annotated[float, Field(gt=0.0, le=100.0, allow_inf_nan=False)] = 3.0
    category: Annotated[str, Field(max_length=MAX_ID)] | None = None


class OpenEpisode(_Strict):
    """Open (or reset) an episode: the task, the start pose's position, the camera and the agent's seed."""

    episode_id: Annotated[str, Field(min_length=1, max_length=MAX_ID)]
    instruction: Text = ""
    kind: Annotated[str, Field(max_length=64)] = "moveto"
    goals: Annotated[list[GoalIn], Field(min_length=1, max_length=MAX_GOALS)]
    start_position: Annotated[list[Coord], Field(min_length=3, max_length=3)]
    camera: Camera
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
    image_goal: Image | None = None


class Pose(_Strict):
    """Where the robot is: base position on the floor (metres, y up) and heading (radians, Habitat's)."""

    position: Annotated[list[Coord], Field(min_length=3, max_length=3)]
    heading: Annotated[float, Field(ge=-1e3, le=1e3, allow_inf_nan=False)]


class StepIn(_Strict):
    """One step: the frame, and for agents that map the depth and pose; the active sub-goal."""

    rgb: Image
    depth: Image | None = None
    pose: Pose | None = None
    collided: bool = False
    subgoal: Annotated[int, Field(ge=0, lt=MAX_GOALS)] = 0
    instruction: Text = ""
    goal_image: Image | None = None  # the active sub-goal's picture, when it is an image goal


class OpenedOut(BaseModel):
    """The reply to opening or resetting an episode."""

    episode: str
    agent: str
    needs: list[str]  # what each step must carry besides the frame: "depth", "pose"


class StepOut(BaseModel):
    """The reply to one step: the action (number and name) and the step index within the episode."""

    episode: str
    step: int
    action: int
    action_name: str
    answer: str | None = None  # the compressed-memory navigator's latest answer
    target: list[float] | None = None  # the world point it walks to
    stats: dict[str, int] | None = None  # the agent's decision counters, for agents that keep them


class AgentOut(BaseModel):
    """What is served: the spec as `navmem eval` records it (name, checkpoint, its hash, options)."""

    agent: str
    checkpoint: str | None
    checkpoint_sha256: str | None
    options: dict[str, str]
    needs: list[str]
    max_episodes: int
    max_batch: int


class ErrorOut(BaseModel):
    """Every refusal: the HTTP status, the field at fault (or null) and one line saying what is wrong."""

    status: int
    field: str | None
    error: str


class ServeError(Exception):
    """A refused request: `status` (4xx), the `field` at fault and one line; the server keeps serving."""

    def __init__(self, status: int, field: str | None, message: str) -> None:
        super().__init__(message)
        self.status = int(status)
        self.field = field
        self.message = message

    def payload(self) -> dict[str, object]:
        """The JSON body of the refusal (`ErrorOut`)."""
        return {"status": self.status, "field": self.field, "error": self.message}


def validation_error(exc: Exception, where: str = "body") -> ServeError:
    """A pydantic ValidationError as one 422 naming the first field at fault."""
    errors = getattr(exc, "errors", None)
    first = errors()[0] if callable(errors) and errors() else None
    if first is None:
        return ServeError(422, None, f"{where}: {exc}")
    loc = ".".join(str(part) for part in first.get("loc", ()) if part != "body")
    field = f"{where}.{loc}" if loc else where
    message = str(first.get("msg", "invalid value"))
    return ServeError(422, field, f"{field}: {message}")
