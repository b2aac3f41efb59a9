"""Reads recorded episodes back from ``.rrd`` files: their settings, per-step reward terms and actions.

A file that ends inside a message (a run killed while writing) is read up to its last complete
message; a file that is not a Rerun recording, or holds no multipick episode, is a ``ValueError``.
"""

from __future__ import annotations

import json
import struct
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from multipick.env.vec_env import REWARD_TERMS
from multipick.recording.layout import STEP

# The .rrd framing: a 12-byte file header starting with this FourCC, then messages that each start
# with a 16-byte header (kind, payload length: two little-endian u64).
RRD_MAGIC = b"RRF2"
FILE_HEADER_BYTES = 12
MESSAGE_HEADER_BYTES = 16
END_OF_STREAM = 0
RRD_FOOTER_MAGIC = b"RRF2FOOT"  # closes the footer a finished file may carry after its stream, then a 4-byte version


@dataclass
class EpisodeRecord:
    """One recorded episode as read back from a file."""

    file: Path
    """The file it came from."""
    root: str
    """Its world root (``""`` for evaluation and play)."""
    number: int
    """Its place among the root's episodes."""
    source: dict
    """What made the recording: ``kind``, ``task``, ``overrides``, ``compiled``, ``agents`` …"""
    world: int
    """Row of the world in its batch."""
    world_seed: int
    """Seed of the world's stream."""
    stream_episode: int
    """Index of the episode in the world's stream."""
    iteration: int | None
    """Training iteration it started in (None outside training)."""
    obstacle_limit: int | None
    """Obstacle slots solid in it under a training curriculum (None: every slot)."""
    contacts_forgiven: int
    """Contacts it was to survive in training (0: none)."""
    collision_share: float
    """Share of ``k_obs`` its contacts paid under a training ramp (1: all of it)."""
    blocked_move_cost: float | None
    """What a blocked move cost when training blocked moves that would touch (None: not blocked)."""
    blocked_move_margin: float
    """Gap (m) to the rigid obstacles inside which training blocked a move that came nearer (0: none)."""
    mid_task_share: float
    """Share of the training episodes started right after an earlier cut (0: none)."""
    first_step: int
    """``step`` value of its frame 0."""
    reward_terms: np.ndarray
    """``(T, A, len(REWARD_TERMS))`` float64, every recorded reward term of every step."""
    actions: np.ndarray
    """``(T, A, n)`` float64, the recorded clipped actions."""
    result: dict = field(default_factory=dict)
    """The environment's episode sums as recorded at the last frame (``outcome``, ``steps``, …)."""

    @property
    def agents(self) -> tuple[str, ...]:
        """Agent names, in the environment's order."""
        return tuple(self.source["agents"])

    @property
    def steps(self) -> int:
        """Steps recorded."""
        return self.reward_terms.shape[0]

    @property
    def label(self) -> str:
        """A short name for messages: file, root and episode number."""
        return f"{self.file.name}:{self.root or '/'}#{self.number}"


def recording_files(path: str | Path) -> list[Path]:
    """The ``.rrd`` files of ``path``: the file itself, or a run folder's ``recordings/*.rrd`` (or a folder's ``*.rrd``).

    Raises:
        ValueError: when there is no such file or the folder holds no recording.
    """
    path = Path(path)
    if path.is_file():
        return [path]
    if path.is_dir():
        folder = path / "recordings" if (path / "recordings").is_dir() else path
        files = sorted(folder.glob("*.rrd"))
        if files:
            return files
        raise ValueError(f"{path} holds no .rrd recording (looked in {folder}/)")
    raise ValueError(f"no recording at {path}: pass an .rrd file or a run folder with recordings/")


def read_episodes(paths: list[Path]) -> list[EpisodeRecord]:
    """Every recorded episode of the files, in file, root and episode order.

    Raises:
        ValueError: for a file that is not a Rerun recording or holds no multipick episode.
    """
    episodes: list[EpisodeRecord] = []
    for path in paths:
        table = _read_table(path)
        found = [] if table is None else _episodes_of(path, table)
        if not found and len(paths) == 1:
            raise ValueError(f"{path} is a Rerun recording but holds no finished multipick episode")
        if not found:
            warnings.warn(f"{path} holds no finished episode", stacklevel=2)
        episodes.extend(found)
    if not episodes:
        raise ValueError(f"none of the {len(paths)} recordings holds a finished multipick episode")
    return episodes


# ---------------------------------------------------------------------- reading a file
def _read_table(path: Path):
    """The file's data as a pandas frame on the ``step`` index (None when nothing is on it), salvaging a
    truncated file."""
    import rerun.chunk as rrc

    def read(file: Path):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a file without its footer (an interrupted run) warns
            store = rrc.RrdReader(file).stream().collect()
            if STEP not in {column.name for column in store.schema().index_columns()}:
                return None  # no episode was written (a run stopped before its first one ended)
            return store.reader(index=STEP).to_pandas()

    head = path.read_bytes()[:4]
    if head != RRD_MAGIC:
        raise ValueError(f"{path} is not a Rerun recording (.rrd files start with {RRD_MAGIC!r}, this one with {head!r})")
    # A file cut inside a message is read up to its last complete one, whether or not this version
    # of rerun would skip the incomplete message by itself (newer ones do, older ones fail)
    complete = complete_prefix_length(path)
    if complete is None or complete >= path.stat().st_size:
        try:
            return read(path)
        except Exception as error:  # noqa: BLE001 - rerun reports a damaged file as a plain RuntimeError
            raise ValueError(f"{path} cannot be read as a Rerun recording: {error}") from None
    with tempfile.TemporaryDirectory() as folder:
        prefix = Path(folder) / path.name
        prefix.write_bytes(path.read_bytes()[:complete])
        try:
            table = read(prefix)
        except Exception as again:  # noqa: BLE001
            raise ValueError(f"{path} is damaged and its first {complete} bytes cannot be read either: {again}") from None
    warnings.warn(
        f"{path} ends inside a message (an interrupted run?): read its first {complete} of "
        f"{path.stat().st_size} bytes, up to the last complete message",
        stacklevel=2,
    )
    return table


def complete_prefix_length(path: str | Path) -> int | None:
    """Bytes of ``path`` up to the end of its last complete message, or None if it is no ``.rrd`` file."""
    data = Path(path).read_bytes()
    if len(data) < FILE_HEADER_BYTES or data[:4] != RRD_MAGIC:
        return None
    position = FILE_HEADER_BYTES
    while position + MESSAGE_HEADER_BYTES <= len(data):
        kind, length = struct.unpack_from("<QQ", data, position)
        end = position + MESSAGE_HEADER_BYTES + length
        if end > len(data):
            break
        position = end
        if kind == END_OF_STREAM:
            # Newer rerun versions end a finished file with a footer after the end of the stream
            if data[position:].endswith(RRD_FOOTER_MAGIC, 0, len(data) - position - 4):
                return len(data)
            break
    return position


# ---------------------------------------------------------------------- episodes of a table
def _episodes_of(path: Path, table) -> list[EpisodeRecord]:
    """The episodes of every world root of one file's table."""
    columns = list(table.columns)
    roots = sorted(c[: -len("/episode:world_seed")] for c in columns if c.endswith("/episode:world_seed"))
    episodes = []
    for root in roots:
        source = _source_of(table, root)
        starts = table[table[f"{root}/episode:world_seed"].notna()]
        for number, (_, row) in enumerate(starts.iterrows()):
            try:
                episodes.append(_episode(path, table, columns, root, number, row, source))
            except IncompleteEpisode as missing:  # the file ends inside it, or it was damaged
                warnings.warn(f"{path}: episode {number} of {root or '/'} is incomplete and skipped ({missing})", stacklevel=2)
    return episodes


class IncompleteEpisode(Exception):
    """A recorded episode lacks some of its values."""


def _episode(path: Path, table, columns: list[str], root: str, number: int, row, source: dict) -> EpisodeRecord:
    """One episode of a root, from its frame-0 row."""
    agents = source["agents"]
    steps = table[STEP].to_numpy()
    first, T = int(row[STEP]), int(_value(row[f"{root}/episode:steps"]))
    rows = table[(steps > first) & (steps <= first + T)]
    terms = np.zeros((T, len(agents), len(REWARD_TERMS)))
    actions = []
    for a, agent in enumerate(agents):
        for t, term in enumerate(REWARD_TERMS):
            terms[:, a, t] = _series(rows, f"{root}/reward/{agent}/{term}:Scalars:scalars", T)
        actions.append(np.stack(_column(rows, f"{root}/action/{agent}:Scalars:scalars", T)))
    result_rows = table[steps == first + T]
    result = {}
    prefix = f"{root}/episode/result:"
    for column in columns:
        if column.startswith(prefix):
            value = result_rows[column].dropna()
            if len(value):
                result[column[len(prefix):]] = _value(value.iloc[0])
    if "outcome" not in result:
        raise IncompleteEpisode("no outcome at its last step")
    iteration = row.get(f"{root}/episode:iteration")
    limit = row.get(f"{root}/episode:obstacle_limit")
    forgiven = row.get(f"{root}/episode:contacts_forgiven")
    share = row.get(f"{root}/episode:collision_share")
    blocked = row.get(f"{root}/episode:blocked_move_cost")
    margin = row.get(f"{root}/episode:blocked_move_margin")
    mid_task = row.get(f"{root}/episode:mid_task_share")
    return EpisodeRecord(
        file=path, root=root, number=number, source=source, world=int(_value(row[f"{root}/episode:world"])),
        world_seed=int(_value(row[f"{root}/episode:world_seed"])),
        stream_episode=int(_value(row[f"{root}/episode:stream_episode"])),
        iteration=None if iteration is None or _missing(iteration) else int(_value(iteration)),
        obstacle_limit=None if limit is None or _missing(limit) else int(_value(limit)),
        contacts_forgiven=0 if forgiven is None or _missing(forgiven) else int(_value(forgiven)),
        collision_share=1.0 if share is None or _missing(share) else float(_value(share)),
        blocked_move_cost=None if blocked is None or _missing(blocked) else float(_value(blocked)),
        blocked_move_margin=0.0 if margin is None or _missing(margin) else float(_value(margin)),
        mid_task_share=0.0 if mid_task is None or _missing(mid_task) else float(_value(mid_task)),
        first_step=first, reward_terms=terms, actions=np.stack(actions, axis=1), result=result,
    )  # fmt: skip


def _source_of(table, root: str) -> dict:
    """The ``run`` values that apply to ``root``: those of the nearest ``…/run`` above it."""
    prefix = root
    while True:
        names = [c for c in table.columns if c.startswith(f"{prefix}/run:")]
        if names:
            row = table.iloc[0]
            source = {}
            for name in names:
                value = _value(row[name])
                key = name.split(":", 1)[1]
                if key in ("agents", "overrides"):
                    value = json.loads(value)
                source[key] = value
            return source
        if not prefix:
            raise ValueError(f"the recording has episodes under {root or '/'} but no run settings above them")
        prefix = prefix.rsplit("/", 1)[0]


def _column(rows, name: str, T: int) -> list:
    """One value per step of column ``name`` in the episode's rows."""
    if name not in rows.columns:
        raise IncompleteEpisode(f"no {name}")
    values = [v for v in rows[name].tolist() if not _missing(v)]
    if len(values) != T:
        raise IncompleteEpisode(f"{name} has {len(values)} values for {T} steps")
    return [np.asarray(v, dtype=np.float64) for v in values]


def _series(rows, name: str, T: int) -> np.ndarray:
    """A scalar column as ``(T,)`` float64."""
    return np.array([float(v.reshape(-1)[0]) for v in _column(rows, name, T)])


def _missing(value) -> bool:
    """Whether a table cell holds nothing."""
    if value is None:
        return True
    try:
        return bool(np.all(np.isnan(value))) if np.ndim(value) == 0 else False
    except TypeError:
        return False


def _value(cell):
    """The single value of a table cell (cells hold arrays of one value)."""
    array = np.asarray(cell)
    if array.dtype == object and array.size == 1:
        return _value(array.reshape(-1)[0])
    if array.size == 1:
        item = array.reshape(-1)[0]
        return item.item() if hasattr(item, "item") else item
    return cell
