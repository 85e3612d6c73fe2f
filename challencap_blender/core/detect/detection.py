"""The detection pass: BlazePose (and hand) landmarks and the subject's masks on every
frame of a clip, in one video-mode stream, or for a long clip in several processes over
overlapping chunks (``detect_video``).

Chunks: the frames are cut into consecutive chunks, each detected by its own process with
its own video-mode tracker. A chunk's process starts WARMUP_FRAMES before the chunk, so
BlazePose's tracking and landmark smoothing settle before its first kept frame; those warm-up
frames are the previous chunk's last ones, and they are how the chunks are stitched: where
both saw someone there, the two must have seen the same person (torso within SAME_PERSON
torso lengths), else the chunk is detected again following the previous chunk's person
(identity kept). Each finished chunk is a checkpoint (core/io/checkpoints.py), so a resumed capture
detects only the chunks it had not finished.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..model.landmarks import NUM_LANDMARKS
from ..model.skeleton import NUM_JOINTS
from ..util.digest import digest
from ..util.progress import CancelFn, ProgressFn, check_cancel, no_progress
from ..util.threads import scoped_budget, share, thread_budget
from ..util.windows import Block, blocks
from .blazepose.models import DEFAULT_POSE_MODEL
from .fingers import NUM_HAND_LANDMARKS, HandDetector
from .keypoints import PoseDetector, bounding_box
from .silhouette import Silhouettes, SilhouetteWriter, mask_shape
from .video import iter_frames, probe


@dataclass
class Detections:
    """What the detection pass over a video found: keypoints (T, 15, 2) px, confidence (T, 15),
    silhouettes (None without segmentation), BlazePose's world joints (T, 15, 3) m (NaN where
    nobody), the seconds spent decoding and detecting, and all 33 of BlazePose's landmarks:
    ``landmarks`` (T, 33, 3) [x px, y px, visibility] and ``landmarks_world`` (T, 33, 3) m."""

    keypoints: np.ndarray
    confidence: np.ndarray
    silhouettes: Silhouettes | None
    world: np.ndarray
    timings: dict[str, float]
    landmarks: np.ndarray | None = None
    landmarks_world: np.ndarray | None = None
    hands_world: np.ndarray | None = None  # (T, 2, 21, 3) m, left and right hand (core/detect/fingers.py)
    hands_pixels: np.ndarray | None = None  # (T, 2, 21, 2) px
    times: np.ndarray | None = None  # (T,) s, each frame's timestamp in the container (NaN: none)

    #: the per-frame arrays (T, ...) among the fields (silhouettes are per frame too, held apart)
    FRAME_ARRAYS = ("keypoints", "confidence", "world", "landmarks", "landmarks_world", "hands_world",
                    "hands_pixels", "times")  # fmt: skip


@dataclass
class DetectOptions:
    """How a detection pass runs: ``segmentation`` (the subject's masks), ``hands`` (the
    hand landmarker on the subject's hands, core/detect/fingers.py), ``subject_box`` (the chosen
    person's first box (4,) px, core/detect/people.py, followed whoever else is in the frame; None:
    whoever the tracker finds), ``input_max_side`` (px the tracker's frames are shrunk to, 0: as
    decoded; the detect_max_side option), ``workers`` (processes for a long clip's chunks:
    0 = auto_workers, 1 = one stream; detect_video only), ``pose_model`` (the BlazePose
    landmark model: 'lite', 'full' or 'heavy') and ``turned`` (keep a tumbling body: the tracker's
    ROI carried on at its spin and turned where it is lost, keypoints.PoseDetector)."""

    segmentation: bool = True
    hands: bool = False
    subject_box: np.ndarray | None = None
    input_max_side: int = 0
    workers: int = 0
    pose_model: str = DEFAULT_POSE_MODEL
    turned: bool = True


def detect_keypoints(
    video: Path,
    frames: range,
    progress: ProgressFn = no_progress,
    cancel: CancelFn | None = None,
    settings: DetectOptions | None = None,
    on_segment: Callable[[int, Detections], None] | None = None,
) -> Detections:
    """BlazePose keypoints (and, as ``settings`` say, the subject's masks and its hands'
    landmarks) for ``frames`` of ``video``, in one stream; ``on_segment`` as detect_frames'."""
    info = probe(video)
    times: list[float] = []
    images = (frame for _, frame in iter_frames(video, frames, times=times))
    segment = None
    if on_segment is not None:

        def segment(start: int, d: Detections) -> None:
            d.times = np.array(times[start : start + len(d.keypoints)], float)
            on_segment(start, d)

    found = detect_frames(images, len(frames), (info.width, info.height), progress, cancel, settings, segment)
    found.times = np.array(times[: len(found.keypoints)], float)
    return found


def detect_frames(
    images: Iterable[np.ndarray],
    count: int,
    image_size: tuple[int, int],
    progress: ProgressFn = no_progress,
    cancel: CancelFn | None = None,
    settings: DetectOptions | None = None,
    on_segment: Callable[[int, Detections], None] | None = None,
) -> Detections:
    """Capture's detection pass on RGB frames (H, W, 3) uint8 of ``image_size`` = (width,
    height): at most ``count`` of them, in order (BlazePose's video-mode tracking). The time
    spent waiting for the next frame is reported as 'decode'. With ``settings.hands``,
    the hand landmarker also runs on the subject's hands (core/detect/fingers.py), timed as
    'hands'. ``on_segment(start, detections)``, where given, receives the frames detected since
    the last segment every SEGMENT_SECONDS of work (start: the first one's position), so a
    killed stream can be taken up where its last segment ends (detect_resumable)."""
    settings = settings or DetectOptions()
    segmentation, hands = settings.segmentation, settings.hands
    T = count
    kp = np.zeros((T, NUM_JOINTS, 2))
    conf = np.zeros((T, NUM_JOINTS))
    world = np.full((T, NUM_JOINTS, 3), np.nan)
    landmarks = np.zeros((T, NUM_LANDMARKS, 3))
    landmarks_world = np.full((T, NUM_LANDMARKS, 3), np.nan)
    (h, w), scale = mask_shape(image_size)
    masks = SilhouetteWriter(h, w) if segmentation else None  # each frame's box, packed and compressed
    timings = {"decode": 0.0, "detect": 0.0} | ({"hands": 0.0} if hands else {})
    hands_world = np.full((T, 2, NUM_HAND_LANDMARKS, 3), np.nan) if hands else None
    hands_pixels = np.full((T, 2, NUM_HAND_LANDMARKS, 2), np.nan) if hands else None
    n = 0
    with (
        PoseDetector(
            segmentation=segmentation,
            subject_box=settings.subject_box,
            input_max_side=settings.input_max_side,
            model=settings.pose_model,
            turned=settings.turned,
        ) as det,
        HandDetector() if hands else contextlib.nullcontext() as hand_detector,
    ):
        progress("detect", 0, T)
        tick = time.perf_counter()
        segment_start, segment_clock = 0, tick
        for t, frame in enumerate(images):
            if t >= T:
                break
            now = time.perf_counter()
            timings["decode"] += now - tick
            check_cancel(cancel)
            kp[t], conf[t] = det.detect(frame)
            world[t] = det.last_world
            landmarks[t], landmarks_world[t] = det.last_landmarks, det.last_landmarks_world
            if masks is not None:
                masks.add(det.last_mask)
            n = t + 1
            tick = time.perf_counter()
            timings["detect"] += tick - now
            if hand_detector is not None:
                hands_world[t], hands_pixels[t] = hand_detector.detect(frame, det.last_landmarks)
                now, tick = tick, time.perf_counter()
                timings["hands"] += tick - now
            progress("detect", t + 1, T)
            if on_segment is not None and tick - segment_clock >= SEGMENT_SECONDS and n < T:
                rows = slice(segment_start, n)
                sil = None if masks is None else masks.build(scale, image_size).subset(rows)
                on_segment(segment_start, Detections(
                    kp[rows].copy(), conf[rows].copy(), sil, world[rows].copy(), dict(timings),
                    landmarks[rows].copy(), landmarks_world[rows].copy(),
                    None if hands_world is None else hands_world[rows].copy(),
                    None if hands_pixels is None else hands_pixels[rows].copy(),
                ))  # fmt: skip
                segment_start, segment_clock = n, time.perf_counter()
    sil = None if masks is None else masks.build(scale, image_size)
    return Detections(
        kp[:n], conf[:n], sil, world[:n], timings, landmarks[:n], landmarks_world[:n],
        None if hands_world is None else hands_world[:n], None if hands_pixels is None else hands_pixels[:n],
    )  # fmt: skip


# --- long clips: overlapping chunks in several processes ---------------------------------------

#: a stream with checkpoints saves what it detected at least this often (s of work): a kill loses no more
SEGMENT_SECONDS = 10.0
#: frames each chunk's process detects before its first kept frame (1 s at 30 fps): BlazePose's
#: tracker and landmark smoothing settle there, and the chunks are stitched on them
WARMUP_FRAMES = 30
#: the most frames in one chunk (5 min at 30 fps): a long take is checkpointed at least this often
CHUNK_FRAMES = 9000
#: clips shorter than this are detected in one stream whatever the workers (a process's start,
#: the networks loaded again, costs about as much as 40 frames)
PARALLEL_MIN_FRAMES = 300
#: the torso distance (torso lengths, median over the shared frames) under which two chunks'
#: detections in their overlap are the same person
SAME_PERSON = 0.5
#: a worker process for each core, at most this many (the networks use more than one thread themselves)
MAX_AUTO_WORKERS = 4


def chunk_name(c: Block) -> str:
    """A detection chunk's checkpoint name, from what it keeps ('detect-0000300-0000600')."""
    return f"detect-{c.keep.start:07d}-{c.keep.stop:07d}"


def auto_workers(count: int, workers: int = 0) -> int:
    """The detection processes for a clip of ``count`` frames: ``workers`` where given (> 0),
    else one per core of this process's thread budget (core/util/threads.py) up to
    MAX_AUTO_WORKERS; always 1 below PARALLEL_MIN_FRAMES. Each process then runs its networks
    on one share of the budget (chunk_threads): on 2 cores, 2 processes of 1 thread detect 1.3-1.5x
    faster than one stream on 2 threads, as BlazePose's small convolutions scale poorly."""
    if count < PARALLEL_MIN_FRAMES:
        return 1
    if workers > 0:
        return workers
    return max(1, min(thread_budget(), MAX_AUTO_WORKERS))


def chunk_threads(n_workers: int) -> int:
    """The threads each chunk's networks run on, wherever it runs (a worker, this process, a
    Ray task): one stream takes the whole budget, ``n_workers`` processes a share each. The
    float sums, and so the landmarks, depend on it: it is part of every detection's key."""
    return thread_budget() if n_workers <= 1 else share(n_workers)


def plan_chunks(count: int, workers: int, chunk_frames: int = CHUNK_FRAMES, warmup: int = WARMUP_FRAMES) -> list[Block]:
    """Consecutive chunks covering ``count`` frames: as many as ``workers`` (rounded up to a
    multiple of it so no process idles at the end), more where a chunk would exceed
    ``chunk_frames``; each but the first decodes ``warmup`` frames before its own, so the first
    keeps that many more frames than the others and every process decodes as many."""
    w = max(warmup, 0)
    n = max(1, workers, math.ceil((count - w) / max(chunk_frames - w, 1)))
    if workers > 1:
        n = workers * math.ceil(n / workers)
    n = min(n, max(1, (count - w) // max(2 * w, 1)))  # each chunk keeps at least twice its warm-up
    # decoded frames per chunk: (count + (n - 1) w) / n; the first keeps them all, the others w fewer
    edges = np.r_[0, w + np.arange(1, n + 1) * (count - w) / n].round().astype(int)
    edges[-1] = count
    return blocks([int(e) for e in edges], count, before=max(warmup, 0))


def _subset(d: Detections, rows: slice) -> Detections:
    """The detections of positions ``rows`` (a slice) of ``d``."""
    arrays = {k: None if getattr(d, k) is None else getattr(d, k)[rows] for k in Detections.FRAME_ARRAYS}
    sil = None if d.silhouettes is None else d.silhouettes.subset(rows)
    return Detections(silhouettes=sil, timings=dict(d.timings), **arrays)


def _concat(parts: list[Detections], timings: dict[str, float]) -> Detections:
    """Consecutive detections joined into one."""
    arrays = {
        k: None if getattr(parts[0], k) is None else np.concatenate([getattr(p, k) for p in parts])
        for k in Detections.FRAME_ARRAYS
    }
    sil = None if parts[0].silhouettes is None else Silhouettes.concatenate([p.silhouettes for p in parts])
    return Detections(silhouettes=sil, timings=timings, **arrays)


def detections_arrays(d: Detections) -> dict[str, np.ndarray | None]:
    """The arrays of ``d`` for a checkpoint (``detections_from_arrays`` reads them back)."""
    out = {k: getattr(d, k) for k in Detections.FRAME_ARRAYS}
    if d.silhouettes is not None:
        out |= d.silhouettes.arrays()
    out["timings"] = np.array([d.timings.get("decode", 0.0), d.timings.get("detect", 0.0), d.timings.get("hands", 0.0)])
    return out


def detections_from_arrays(a: dict[str, np.ndarray]) -> Detections:
    """The Detections ``detections_arrays`` saved."""
    sil = Silhouettes.from_arrays(a)
    decode, detect, hands = (float(v) for v in a["timings"])
    timings = {"decode": decode, "detect": detect} | ({"hands": hands} if "hands_world" in a else {})
    return Detections(silhouettes=sil, timings=timings, **{k: a.get(k) for k in Detections.FRAME_ARRAYS})


#: a clip whose frame intervals stray more than VFR_TOLERANCE from their median in at least
#: VFR_SHARE of them (and at least 3) has a variable frame rate (a phone's; a dropped frame is not that)
VFR_TOLERANCE = 0.25
VFR_SHARE = 0.05


def frame_rate_spread(times: np.ndarray | None) -> tuple[float, float] | None:
    """(shortest, longest) frame interval (s) of a variable-frame-rate clip's timestamps (T,)
    s, or None where the rate is constant (or there are too few timestamps to tell)."""
    if times is None:
        return None
    dt = np.diff(np.asarray(times, float))
    dt = dt[np.isfinite(dt) & (dt > 0)]
    if len(dt) < 4:
        return None
    median = float(np.median(dt))
    off = np.abs(dt - median) > VFR_TOLERANCE * median
    variable = off.sum() >= max(3, VFR_SHARE * len(dt))
    return (float(dt.min()), float(dt.max())) if variable else None


def same_person(a: Detections, b: Detections) -> bool | None:
    """Whether two detections of the same frames saw the same person: their torsos' median
    distance, over the frames where both saw one, under SAME_PERSON torso lengths. None where
    no frame shows a torso in both (nothing to compare)."""
    from .people import torso_boxes

    ca, la = torso_boxes(a.keypoints, a.confidence)
    cb, lb = torso_boxes(b.keypoints, b.confidence)
    both = np.isfinite(la) & np.isfinite(lb) & (la > 1.0) & (lb > 1.0)
    if not both.any():
        return None
    gap = np.linalg.norm(ca[both] - cb[both], axis=-1) / np.maximum(la[both], lb[both])
    return bool(np.median(gap) < SAME_PERSON)


def _last_box(d: Detections) -> np.ndarray | None:
    """The bounding box (4,) px of the last frame of ``d`` in which someone was seen."""
    for t in range(len(d.keypoints) - 1, -1, -1):
        box = bounding_box(d.keypoints[t], d.confidence[t])
        if box is not None:
            return box
    return None


def _box_at(previous: Detections, warmup: int) -> np.ndarray | None:
    """The person ``previous`` (a chunk) followed, where the next chunk's warm-up of ``warmup``
    frames starts: their box in the last frame at or before it that saw them."""
    return _last_box(_subset(previous, slice(0, len(previous.keypoints) - warmup + 1)))


def _segment_name(name: str, start: int, stop: int) -> str:
    return f"{name}-seg-{start:07d}-{stop:07d}"


def _saved_segments(checkpoints, name: str, key: str) -> Detections | None:
    """The segments of stream ``name`` saved from its first frame on, joined (None: none): each
    next one must start at or before where the joined ones end (a resumed stream's segments
    overlap by its warm-up) and is taken from there."""
    spans = []
    for stage in checkpoints.stages():
        head, _, span = stage.rpartition("-seg-")
        if head == name and len(span.split("-")) == 2:
            spans.append(tuple(int(v) for v in span.split("-")))
    parts, end = [], 0
    for start, stop in sorted(spans):
        if start > end or stop <= end:
            continue
        saved = checkpoints.load(_segment_name(name, start, stop), digest(key, start, stop))
        if saved is None:
            break
        parts.append(_subset(detections_from_arrays(saved[0]), slice(end - start, None)))
        end = stop
    return _concat(parts, dict(parts[-1].timings)) if parts else None


def detect_resumable(
    video: Path,
    frames: range,
    progress: ProgressFn = no_progress,
    cancel: CancelFn | None = None,
    settings: DetectOptions | None = None,
    checkpoints=None,
    name: str = "detect",
    key: str = "",
) -> Detections:
    """detect_keypoints that keeps its work as it goes: every SEGMENT_SECONDS the frames detected
    since the last segment are saved into ``checkpoints`` (stage ``name``-seg-A-B, positions in
    ``frames``, under ``key`` and the person followed). Resuming, the segments saved from the
    first frame on are taken back and only the rest is detected, from WARMUP_FRAMES before it so
    the tracker settles there; where those warm-up frames show another person than the segments,
    the whole range is detected again. Without ``checkpoints``: detect_keypoints."""

    settings = settings or DetectOptions()
    if checkpoints is None:
        return detect_keypoints(video, frames, progress, cancel, settings)
    box = None if settings.subject_box is None else np.asarray(settings.subject_box, float)
    key = digest(key, box)

    def run(start: int, settings: DetectOptions) -> Detections:
        def save(first: int, d: Detections) -> None:
            a, b = start + first, start + first + len(d.keypoints)
            checkpoints.save(_segment_name(name, a, b), digest(key, a, b), detections_arrays(d))

        report = lambda stage, done, _total: progress(stage, start + done, len(frames))  # noqa: E731
        return detect_keypoints(video, frames[start:], report, cancel, settings, save)

    done = _saved_segments(checkpoints, name, key)
    if done is None:
        return run(0, settings)
    k = len(done.keypoints)
    if k >= len(frames):
        return _subset(done, slice(0, len(frames)))
    start = max(k - WARMUP_FRAMES, 0)
    follow = _box_at(done, k - start) if box is not None else None
    rest = run(start, replace(settings, subject_box=follow if follow is not None else settings.subject_box))
    n = k - start
    if n and same_person(_subset(done, slice(start, k)), _subset(rest, slice(0, n))) is False:
        return run(0, settings)
    return _concat([done, _subset(rest, slice(n, None))], dict(rest.timings))


def detect_chunk(job: tuple) -> Detections:
    """One chunk in a worker process or a cluster's task: (index, video, video frame range,
    DetectOptions, whether to look for the subject near its box first, Checkpoints or None, the
    chunk's name, its key, its network threads: chunk_threads)."""
    index, video, frames, settings, near, checkpoints, name, key, threads = job
    with scoped_budget(threads):
        return _detect_chunk_here(index, video, frames, settings, near, checkpoints, name, key)


def _detect_chunk_here(index, video, frames, settings, near, checkpoints, name, key) -> Detections:
    from .workers import shared

    counts, cancelled = shared.get("counts"), shared.get("cancelled")

    def progress(_stage, done, _total):
        if counts is not None:
            counts[index] = done

    cancel = (lambda: cancelled.is_set()) if cancelled is not None else None
    if near and settings.subject_box is not None:
        settings = replace(settings, subject_box=_nearest_person(video, frames.start, settings.subject_box))
    return detect_resumable(video, frames, progress, cancel, settings, checkpoints, name, key)


def _nearest_person(video: Path, frame: int, box: np.ndarray) -> np.ndarray | None:
    """The box of the person in ``frame`` most like ``box`` (overlap, then centre distance and
    size), among those core.detect.people finds; None where nobody is there (then whoever comes)."""
    from .keypoints import box_iou
    from .people import people_in_frame

    with PoseDetector(segmentation=False) as detector:
        image = next((im for _, im in iter_frames(video, range(frame, frame + 1))), None)
        boxes = [] if image is None else people_in_frame(detector.detect_still, image, tiles=False)
    if not boxes:
        return None
    size = float(np.sqrt(np.prod(box[2:] - box[:2])))
    score = [
        box_iou(b, box) - np.linalg.norm((b[:2] + b[2:] - box[:2] - box[2:]) / 2) / max(size, 1.0)
        - abs(np.log(max(float(np.sqrt(np.prod(b[2:] - b[:2]))), 1.0) / max(size, 1.0)))
        for b in boxes
    ]  # fmt: skip
    return boxes[int(np.argmax(score))]


def detect_video(  # noqa: PLR0913 (the pass, its reporting, its checkpoints and where it runs)
    video: Path,
    frames: range,
    settings: DetectOptions | None = None,
    progress: ProgressFn = no_progress,
    cancel: CancelFn | None = None,
    checkpoints=None,
    key: str = "",
    runner=None,
    pool=None,
) -> Detections:
    """detect_keypoints for a whole clip, in ``settings.workers`` processes over overlapping
    chunks (module docstring; 0 = auto_workers, 1 = in this process); the result matches one
    stream's within the tracker's float noise. ``runner(fn, jobs)``, where given, runs the chunks instead
    of this machine's processes (a cluster's tasks: batch.py's Ray engine): it calls ``fn(job)``
    for each job, anywhere, and yields (job, result) as each finishes. ``pool``: processes
    started ahead for the chunks (core.detect.workers.WorkerPool.start; the caller closes it). ``checkpoints``
    (core/io/checkpoints.Checkpoints) keeps each finished chunk under ``key`` + the chunk, and a
    resumed run takes those back instead of detecting them.
    ``timings``: one stream's 'decode', 'detect' (and 'hands'); for several chunks 'detect' the
    wall time of the whole pass and 'decode' 0 (inside it); 'chunks', 'redetected_chunks'
    (those detected again to keep the person), 'processes' (n_workers) and 'threads' (each
    chunk's network threads, chunk_threads: part of ``key``, as the landmarks depend on it)."""
    settings = settings or DetectOptions()
    count = len(frames)
    n_workers = auto_workers(count, settings.workers)
    threads = chunk_threads(n_workers)
    with scoped_budget(threads):
        found = _detect_chunked(video, frames, settings, (progress, cancel), checkpoints, digest(key, threads),
                                (runner, pool), n_workers)  # fmt: skip
    found.timings |= {"threads": float(threads), "processes": float(n_workers)}
    return found


def _detect_chunked(video, frames, settings, report, checkpoints, key, where, n_workers) -> Detections:
    """detect_video's pass, on this process's budget of chunk_threads(n_workers) threads;
    ``report``: (progress, cancel); ``where``: (runner, pool)."""
    (progress, cancel), (runner, pool) = report, where
    count = len(frames)
    chunks = plan_chunks(count, n_workers, CHUNK_FRAMES, WARMUP_FRAMES)
    pass_ = _ChunkedPass(video, frames, settings, chunks, cancel, checkpoints, key)
    todo = [i for i in range(len(chunks)) if i not in pass_.results]
    wall = time.perf_counter()
    total = sum(len(pass_.video_range(c)) for c in chunks)
    done_before = sum(len(pass_.video_range(chunks[i])) for i in pass_.results)
    # detect_chunk's jobs (a chunk after the first looks for the chosen person near their box first)
    jobs = [(i, video, pass_.video_range(chunks[i]), settings, chunks[i].first > 0, checkpoints,
             chunk_name(chunks[i]), pass_.keys[i], thread_budget()) for i in todo]  # fmt: skip
    if runner is not None and n_workers > 1 and len(todo) > 1:
        offset = done_before
        remote = [(*job[:5], None, *job[6:]) for job in jobs]  # a cluster's task may not see this disk
        for job, d in runner(detect_chunk, remote):
            pass_.finished(job[0], d)
            offset += len(pass_.video_range(chunks[job[0]]))
            progress("detect", offset, total)
            check_cancel(cancel)
    elif n_workers == 1 or len(todo) <= 1:
        pass_.in_this_process(todo, lambda done: progress("detect", done_before + done, total))
    else:
        from .workers import detect_in_processes

        detect_in_processes(jobs, len(chunks), n_workers, (progress, cancel), done_before, total, pass_.finished,
                            pool)  # fmt: skip
    parts, redetected = pass_.stitched()
    progress("detect", total, total)
    timings = {"decode": 0.0, "detect": time.perf_counter() - wall}  # several chunks: wall time, decode inside
    if len(chunks) == 1:  # one stream: its own split of decoding, detecting and the hands
        timings = dict(parts[0].timings)
    return _concat(parts, timings | {"chunks": float(len(chunks)), "redetected_chunks": float(redetected)})


class _ChunkedPass:
    """detect_video's chunks: their video frame ranges, their results so far (checkpointed as
    each finishes) and the stitching of the chunks into one take."""

    def __init__(self, video, frames, settings: DetectOptions, chunks, cancel, checkpoints, key: str):

        self.video, self.frames, self.settings, self.chunks = video, frames, settings, chunks
        self.cancel, self.checkpoints = cancel, checkpoints
        self.keys = [digest(key, c.first, c.keep.start, c.keep.stop) for c in chunks]
        self.results: dict[int, Detections] = {}
        if checkpoints is not None:
            for i, c in enumerate(chunks):
                saved = checkpoints.load(chunk_name(c), self.keys[i])
                if saved is not None:
                    self.results[i] = detections_from_arrays(saved[0])

    def video_range(self, c: Block) -> range:
        """The video frames a chunk decodes, its warm-up included."""
        return range(self.frames[c.first], self.frames[c.keep.stop - 1] + 1, self.frames.step)

    def finished(self, i: int, d: Detections) -> None:
        """Chunk ``i``'s detections, kept (and checkpointed)."""
        self.results[i] = d
        if self.checkpoints is not None:
            self.checkpoints.save(chunk_name(self.chunks[i]), self.keys[i], detections_arrays(d))
            self.checkpoints.discard(f"{chunk_name(self.chunks[i])}-seg-")  # the whole chunk holds them

    def detect(self, c: Block, report, box) -> Detections:
        """One chunk detected here, following the person in ``box`` (or whoever the tracker finds),
        its work saved as it goes (detect_resumable)."""
        settings = replace(self.settings, subject_box=box)
        i = self.chunks.index(c)
        return detect_resumable(self.video, self.video_range(c), report, self.cancel, settings,
                                self.checkpoints, chunk_name(c), self.keys[i])  # fmt: skip

    def in_this_process(self, todo: list[int], report) -> None:
        """The chunks ``todo`` one after another in this process; ``report(frames done)``."""
        offset, subject_box = 0, self.settings.subject_box
        for i in todo:
            c = self.chunks[i]
            box = subject_box  # nobody chosen: each chunk follows whoever BlazePose finds, as one stream does
            if subject_box is not None and i > 0:  # the chosen person where this chunk's warm-up starts
                box = _box_at(self.results[i - 1], c.keep.start - c.first) if i - 1 in self.results else subject_box
            self.finished(i, self.detect(c, lambda _s, d, _n, base=offset: report(base + d), box))
            offset += len(self.video_range(c))

    def stitched(self) -> tuple[list[Detections], int]:
        """Each chunk's kept frames, in order, and how many chunks were detected again: a chunk's
        warm-up must show the previous chunk's person, else it is detected again following them."""
        parts, redetected = [], 0
        for i, c in enumerate(self.chunks):
            d = self.results[i]
            if i > 0 and c.keep.start > c.first:
                prev = self.results[i - 1]
                n = c.keep.start - c.first
                if same_person(_subset(prev, slice(len(prev.keypoints) - n, None)), _subset(d, slice(0, n))) is False:
                    check_cancel(self.cancel)
                    d = self.detect(c, no_progress, _box_at(prev, n))
                    self.finished(i, d)
                    redetected += 1
                d = _subset(d, slice(n, None))
            parts.append(d)
        return parts, redetected
