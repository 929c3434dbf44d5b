"""The web server of ``sb3-iobc play``: one page, one websocket per player, a :class:`Game` per connection.

Messages from the page are JSON objects with an ``op``: ``new`` (mode, level, scenario_set, seed, scenario_index),
``complete`` (words), ``play`` (text), ``step``, ``rewind``, ``overlay`` (on), ``save``, ``load`` (data). Answers
carry a ``type``: ``hello``, ``state``, ``completion``, ``episode`` or ``error`` (a one-line message).
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.responses import FileResponse
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from relegsim_env.core.levels import NUM_LEVELS
from relegsim_env.core.scenario import SCENARIO_SETS
from relegsim_env.core.terrain import FIELD_TYPES
from sb3_iobc.app.play.game import MODES, Game, GameError, Opponent, replay_game

STATIC = Path(__file__).parent / "static"


class PlayConfig:
    """What the server was started with: the attacker for the defender and watch modes, the first game's level.

    :param opponent: the model or guide that plays the attacker where no person does
    :param level: the level a page opens on
    :param map_size: cells a side (the model's, when one is given)
    """

    def __init__(self, opponent: Opponent, level: int = 1, map_size: int = 32) -> None:
        self.opponent, self.level, self.map_size = opponent, level, map_size


def _int(msg: dict[str, Any], key: str, default: int | None) -> int | None:
    value = msg.get(key, default)
    if value is None or value == "":
        return default
    try:
        return int(value)
    except (TypeError, ValueError):
        raise GameError(f"{key} must be an integer, got {value!r}") from None


def handle(game: Game | None, msg: dict[str, Any], config: PlayConfig) -> tuple[Game | None, dict[str, Any]]:
    """One message → the (possibly new) game and the answer. Pure Python, so tests can call it without a server."""
    op = msg.get("op")
    if op == "new":
        mode = str(msg.get("mode", "attacker"))
        level = _int(msg, "level", config.level)
        seed = _int(msg, "seed", 0)
        index = _int(msg, "scenario_index", None)
        assert level is not None and seed is not None
        game = Game(mode, level, str(msg.get("scenario_set", "train")), seed, config.map_size, config.opponent, index)
        return game, {"type": "state", "state": game.state()}
    if op == "load":
        game = replay_game(msg.get("data"))
        return game, {"type": "state", "state": game.state()}
    if game is None:
        raise GameError("start a game first")
    if op == "complete":
        words = msg.get("words", [])
        if not isinstance(words, list) or not all(isinstance(w, str) for w in words):
            raise GameError("complete: words must be a list of strings")
        return game, {"type": "completion", "words": words, **game.complete(words)}
    if op == "play":
        return game, {"type": "state", "state": game.play(str(msg.get("text", "")))}
    if op == "step":
        if game.mode != "watch":
            raise GameError("step is for watch mode; type a command and press Enter")
        return game, {"type": "state", "state": game.advance()}
    if op == "rewind":
        return game, {"type": "state", "state": game.rewind(_int(msg, "steps", 1) or 1)}
    if op == "overlay":
        game.value_overlay = bool(msg.get("on"))
        return game, {"type": "info", "overlay": game.value_overlay}
    if op == "save":
        return game, {"type": "episode", "data": game.episode()}
    raise GameError(f"unknown op {op!r}")


LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")


def create_app(config: PlayConfig, allowed_hosts: tuple[str, ...] = LOOPBACK_NAMES) -> Starlette:
    """The Starlette app: ``/`` the page, ``/static`` its script and style, ``/ws`` the game.

    :param allowed_hosts: the names the page may be reached by (the ``Host`` header), ``("*",)`` for any: a DNS
        rebinding site has Origin and Host both its own name, so the Origin check alone would let it in
    """

    async def index(request: Any) -> FileResponse:
        return FileResponse(STATIC / "index.html")

    async def ws(websocket: WebSocket) -> None:
        # Browsers let any site open a websocket to localhost: only the page this server sent may play.
        origin = websocket.headers.get("origin")
        if origin is not None and urlsplit(origin).netloc != websocket.headers.get("host"):
            await websocket.close(code=1008)
            return
        await websocket.accept()
        terrain = [[f.name, "#{:02x}{:02x}{:02x}".format(*f.color)] for f in FIELD_TYPES]
        hello = {"type": "hello", "modes": list(MODES), "levels": NUM_LEVELS, "scenario_sets": list(SCENARIO_SETS),
                 "opponent": config.opponent.name, "level": config.level, "map_size": config.map_size,
                 "terrain": terrain}  # fmt: skip
        await websocket.send_json(hello)
        game: Game | None = None
        try:
            while True:
                text = await websocket.receive_text()
                try:
                    msg = json.loads(text)
                    if not isinstance(msg, dict):
                        raise GameError("a message must be a JSON object")
                    # The simulation and the model run in a worker thread: the server keeps answering meanwhile.
                    game, answer = await asyncio.to_thread(handle, game, msg, config)
                except (GameError, ValueError) as exc:
                    answer = {"type": "error", "message": str(exc)}
                await websocket.send_json(answer)
        except WebSocketDisconnect:
            return

    routes = [Route("/", index), WebSocketRoute("/ws", ws), Mount("/static", StaticFiles(directory=STATIC), name="static")]
    return Starlette(routes=routes, middleware=[Middleware(TrustedHostMiddleware, allowed_hosts=list(allowed_hosts))])


def serve(config: PlayConfig, host: str = "127.0.0.1", port: int = 8000) -> None:
    """Run the app with uvicorn until Ctrl-C (bound to localhost unless ``host`` says otherwise)."""
    import uvicorn

    print(f"sb3-iobc play: open http://{host}:{port}/ (Ctrl-C stops)")
    # Exposed on purpose (--host): the page answers to that name too; on 0.0.0.0 / :: to any name.
    allowed = ("*",) if host in ("0.0.0.0", "::") else tuple(dict.fromkeys((*LOOPBACK_NAMES, host)))
    uvicorn.run(create_app(config, allowed), host=host, port=port, log_level="warning")
