"""Reading a mission file: bounded, and strict YAML (the first boundary of :mod:`gcs.mission.loader`).

* the path must be a regular file (a device such as ``/dev/zero``, a FIFO or a folder is refused before
  it is opened) of at most MAX_FILE_BYTES, read with one bounded ``read``;
* the text is UTF-8 YAML read by the safe loader (plain YAML types only, never Python objects), with
  duplicate keys refused (YAML keeps the last one silently), at most MAX_YAML_NODES nodes once aliases
  are expanded (an alias bomb is refused before it is built) and at most MAX_YAML_DEPTH levels.

Every refusal is a :class:`gcs.errors.MissionError`: ``PATH: FIELD: what was expected``.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import yaml
from yaml.nodes import MappingNode, ScalarNode, SequenceNode

from gcs.errors import MissionError
from gcs.mission.limits import MAX_FILE_BYTES, MAX_YAML_DEPTH, MAX_YAML_NODES

__all__ = ["read_mission_text", "parse_yaml"]

# libyaml's C parser when PyYAML was built with it (7x faster on large missions); the constructor is
# PyYAML's safe one in either case (plain YAML types only)
_BASE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_MERGE_TAG = "tag:yaml.org,2002:merge"
_DEPTH_SAFE = 2000


def read_mission_text(path: str | Path) -> str:
    """The text of a mission file: a regular file of at most MAX_FILE_BYTES, UTF-8."""
    p = str(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise MissionError(p, "", "file not found") from None
    except OSError as exc:
        raise MissionError(p, "", f"cannot read file ({exc.strerror or exc.__class__.__name__})") from None
    if stat.S_ISDIR(st.st_mode):
        raise MissionError(p, "", "is a folder, expected a mission file")
    if not stat.S_ISREG(st.st_mode):
        raise MissionError(p, "", "not a regular file (a device, FIFO or socket is never read)")
    if st.st_size > MAX_FILE_BYTES:
        raise MissionError(p, "", f"file of {st.st_size:,} bytes is larger than the limit of {MAX_FILE_BYTES:,} bytes")
    try:
        # O_NONBLOCK: a file swapped for a FIFO after the stat does not block the open
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise MissionError(p, "", "not a regular file (a device, FIFO or socket is never read)")
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise MissionError(p, "", f"cannot read file ({exc.strerror or exc.__class__.__name__})") from None
    if len(data) > MAX_FILE_BYTES:
        raise MissionError(p, "", f"file is larger than the limit of {MAX_FILE_BYTES:,} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MissionError(p, "", f"cannot read file (not UTF-8 text: byte {exc.start})") from None


def _key_text(node) -> str:
    return node.value if isinstance(node, ScalarNode) else f"<{node.__class__.__name__}>"


def _path(chain) -> str:
    parts = []
    while chain is not None:
        chain, part = chain
        parts.append(part)
    out = ""
    for part in reversed(parts):
        out += f"[{part}]" if isinstance(part, int) else (("." if out else "") + part)
    return out


def _check_nodes(p: str, root) -> None:
    """Duplicate keys (with the path of the mapping) and the expanded node count, in one iterative walk
    of the composed node graph (aliases are the same node object met again). Paths are kept as linked
    (parent, part) pairs and written out only for a message."""
    count = 0
    stack = [(root, None)]
    pop, push = stack.pop, stack.append
    while stack:
        node, chain = pop()
        count += 1
        if count > MAX_YAML_NODES:
            raise MissionError(p, "", f"more than {MAX_YAML_NODES:,} YAML nodes once aliases are expanded (the limit)")
        cls = node.__class__
        if cls is MappingNode:
            seen: dict = {}
            for knode, vnode in node.value:
                if knode.tag == _MERGE_TAG:
                    push((vnode, chain))
                    continue
                text = _key_text(knode)
                key = (knode.tag, text) if knode.__class__ is ScalarNode else id(knode)
                sub = (chain, text)
                if key in seen:
                    raise MissionError(p, _path(sub), f"duplicate key (line {seen[key]} and line "
                                                      f"{knode.start_mark.line + 1}; YAML would keep the last silently)")
                seen[key] = knode.start_mark.line + 1
                if knode.__class__ is not ScalarNode:
                    push((knode, sub))
                else:
                    count += 1
                push((vnode, sub))
        elif cls is SequenceNode:
            for q, item in enumerate(node.value):
                push((item, (chain, q)))


def _yaml_problem(p: str, exc: yaml.YAMLError, what: str = "not valid YAML") -> MissionError:
    mark = getattr(exc, "problem_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "?"
    problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
    return MissionError(p, "", f"{what} at {where}: {problem}")


def _check_depth(p: str, text: str) -> None:
    """The nesting depth from libyaml's event stream (a state machine: it does not recurse), before
    the composer, which recurses in C and overflows the stack on ``[[[[...`` 100,000 deep."""
    depth = 0
    opens, closes = (yaml.SequenceStartEvent, yaml.MappingStartEvent), (yaml.SequenceEndEvent, yaml.MappingEndEvent)
    try:
        for ev in yaml.parse(text, Loader=_BASE_LOADER):
            if isinstance(ev, opens):
                depth += 1
                if depth > MAX_YAML_DEPTH:
                    raise MissionError(p, "", f"YAML nested deeper than the limit of {MAX_YAML_DEPTH} levels "
                                              f"(line {ev.start_mark.line + 1})")
            elif isinstance(ev, closes):
                depth -= 1
    except yaml.YAMLError as exc:
        raise _yaml_problem(p, exc) from None


def parse_yaml(text: str, path: str) -> Any:
    """Plain data of a YAML document (safe constructors only), checked by :func:`_check_depth` and
    :func:`_check_nodes` first."""
    p = str(path)
    # every level of nesting takes one of these characters: below _DEPTH_SAFE of them in all, libyaml's
    # composer cannot overflow its stack and the event pass (a second parse) is skipped
    if sum(text.count(c) for c in "[{-:?") > _DEPTH_SAFE:
        _check_depth(p, text)
    loader = _BASE_LOADER(text)
    try:
        try:
            node = loader.get_single_node()
        except yaml.YAMLError as exc:
            raise _yaml_problem(p, exc) from None
        except RecursionError:
            raise MissionError(p, "", f"YAML nested deeper than the limit of {MAX_YAML_DEPTH} levels") from None
        if node is None:
            return None
        _check_nodes(p, node)
        try:
            return loader.construct_document(node)
        except yaml.YAMLError as exc:
            raise _yaml_problem(p, exc, "not usable YAML") from None
        except (RecursionError, MemoryError):
            raise MissionError(p, "", "YAML too deeply nested or too large") from None
    finally:
        loader.dispose()
