"""Mask groups from the user: ``--groups NAME=PATTERN[,PATTERN...] ...`` or ``--groups-file FILE.yaml``.

Both give a :class:`~bagbc.sim.groups.GroupSpec` in the pattern language of the built-in groups
(see :mod:`bagbc.sim.groups`): entity-name globs, ``@robot``, ``@attr:NAME``. The masks are the
groups in the order given. ``--groups`` keeps the task's dropped entities and ground height; a
file may set its own::

    groups:                  # mask name -> one pattern or a list of them, in mask order
      cube: cube
      robot: ["@robot", camera_link, camera_base_link]
    drop: [ground, table-workspace]   # optional: entities removed from the cloud
    ground_z: 0.001                   # optional: background at or below this height is ground
    env: PickCube-v1                  # optional: the env id the file is for (checked)

While :func:`bagbc.registry.user_groups` is in force (``bagbc convert``, ``bagbc inspect --env``),
the task lookup answers with these groups instead of the declared ones.
"""

from __future__ import annotations

from pathlib import Path

from bagbc.errors import UserError
from bagbc.sim.groups import DROP, GroupSpec, check_pattern, grouped_entities

#: Names the dataset's statistics use for the points outside the masks.
RESERVED = ("background", "padding")

_FILE_KEYS = ("groups", "drop", "ground_z", "env")


def _spec(masks: list[tuple[str, tuple[str, ...]]], where: str, base: GroupSpec, drop=None,
          ground_z=None) -> GroupSpec:
    if not masks:
        raise UserError(f"{where}: no groups given (at least one NAME=PATTERN)")
    if len(masks) > DROP - 2:
        raise UserError(f"{where}: {len(masks)} groups, at most {DROP - 2}")
    seen = set()
    for name, patterns in masks:
        if name in RESERVED:
            raise UserError(f"{where}: '{name}' is reserved for the points outside the masks; choose another name")
        if name in seen:
            raise UserError(f"{where}: group '{name}' is given twice")
        seen.add(name)
        if not patterns or not all(patterns):
            raise UserError(f"{where}: group '{name}' has an empty pattern")
        for p in patterns:
            try:
                check_pattern(p)
            except UserError as e:
                raise UserError(f"{where}: {e}") from None
    return GroupSpec(tuple(n for n, _ in masks), tuple(p for _, p in masks),
                     drop=base.drop if drop is None else tuple(drop),
                     ground_z=base.ground_z if ground_z is None else float(ground_z))


def parse_group_args(items, base: GroupSpec) -> GroupSpec:
    """``["cube=cube", "robot=@robot,camera_link"]`` -> a GroupSpec; drop and ground height from ``base``."""
    masks = []
    for item in items:
        name, eq, rest = item.partition("=")
        if not eq or not name.strip():
            raise UserError(f"--groups: '{item}' is not NAME=PATTERN[,PATTERN...]")
        masks.append((name.strip(), tuple(p.strip() for p in rest.split(","))))
    return _spec(masks, "--groups", base)


def load_groups_file(path: Path, base: GroupSpec, env_id: str | None = None) -> GroupSpec:
    """A YAML groups file (see the module doc) -> a GroupSpec; what it leaves out comes from ``base``."""
    import yaml

    path = Path(path)
    where = f"--groups-file {path}"
    try:
        text = path.read_text()
    except OSError as e:
        raise UserError(f"{where}: cannot read it: {e.strerror or e}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise UserError(f"{where}: not valid YAML{at}: {getattr(e, 'problem', None) or e}") from None
    if not isinstance(doc, dict) or "groups" not in doc:
        raise UserError(f"{where}: expected a mapping with 'groups: {{NAME: PATTERN or [PATTERN, ...]}}'")
    unknown = [str(k) for k in doc if k not in _FILE_KEYS]
    if unknown:
        raise UserError(f"{where}: unknown key(s) {', '.join(unknown)} (the keys are {', '.join(_FILE_KEYS)})")
    if env_id is not None and doc.get("env") is not None and str(doc["env"]) != env_id:
        raise UserError(f"{where}: the file is for {doc['env']}, not {env_id}")
    groups = doc["groups"]
    if not isinstance(groups, dict):
        raise UserError(f"{where}: 'groups' must map each mask name to a pattern or a list of patterns")
    masks = []
    for name, pats in groups.items():
        pats = [pats] if isinstance(pats, str) else pats
        if not isinstance(pats, list) or not all(isinstance(p, str) for p in pats):
            raise UserError(f"{where}: group '{name}': a pattern is a string, or a list of strings "
                            "(quote patterns that start with @ or *)")
        masks.append((str(name), tuple(p.strip() for p in pats)))
    drop = doc.get("drop")
    if drop is not None:
        drop = [drop] if isinstance(drop, str) else drop
        if not isinstance(drop, list) or not all(isinstance(p, str) for p in drop):
            raise UserError(f"{where}: 'drop' must be a pattern or a list of patterns")
    ground_z = doc.get("ground_z")
    if ground_z is not None and (isinstance(ground_z, bool) or not isinstance(ground_z, (int, float))):
        raise UserError(f"{where}: 'ground_z' must be a number (metres), not {ground_z!r}")
    return _spec(masks, where, base, drop=drop, ground_z=ground_z)


def user_group_spec(groups, groups_file: Path | None, base: GroupSpec, env_id: str) -> tuple[GroupSpec | None, str]:
    """The spec from ``--groups`` or ``--groups-file`` (None when neither is given) and where it came from."""
    if groups and groups_file is not None:
        raise UserError("--groups and --groups-file: give one of them")
    if groups_file is not None:
        return load_groups_file(groups_file, base, env_id), f"--groups-file {groups_file}"
    if groups:
        return parse_group_args(groups, base), "--groups"
    return None, "built-in"


def group_matches(env, spec: GroupSpec) -> dict:
    """What each mask of ``spec`` takes in ``env``'s scene now: ``{"masks": [{"actor": [names], "link":
    [names]}, ... in mask order], "background": {...}, "dropped": {...}, "taken": [[names], ...]}``,
    ``taken`` being what each mask's patterns match that an earlier mask or the drop list has."""
    by_code, taken = grouped_entities(env, spec)

    def kinds(code: int) -> dict:
        out = {"actor": [], "link": []}
        for entity, kind in by_code.get(code, []):
            out[kind].append(entity)
        return out

    return {"masks": [kinds(g) for g in range(spec.num_groups)], "background": kinds(spec.background),
            "dropped": kinds(DROP), "taken": [taken.get(g, []) for g in range(spec.num_groups)]}


def merge_matches(into: dict | None, more: dict) -> dict:
    """The union of two :func:`group_matches` (over episodes), names sorted."""
    def union(a: dict, b: dict) -> dict:
        return {k: sorted(set(a.get(k, [])) | set(b.get(k, []))) for k in ("actor", "link")}

    if into is None:
        into = {"masks": [{} for _ in more["masks"]], "background": {}, "dropped": {},
                "taken": [[] for _ in more["masks"]]}
    return {"masks": [union(a, b) for a, b in zip(into["masks"], more["masks"])],
            "background": union(into["background"], more["background"]),
            "dropped": union(into["dropped"], more["dropped"]),
            "taken": [sorted(set(a) | set(b)) for a, b in zip(into["taken"], more["taken"])]}


def check_nonempty(matches: dict, spec: GroupSpec, env_id: str) -> None:
    """Every mask must take at least one entity of the scene."""
    for name, patterns, kinds, taken in zip(spec.names, spec.patterns, matches["masks"], matches["taken"]):
        if not any(kinds.values()):
            what = (f"what it matches ({', '.join(taken[:4])}{', ...' if len(taken) > 4 else ''}) is in an earlier "
                    "group or dropped" if taken else "it matches nothing")
            raise UserError(f"group '{name}' ({','.join(patterns)}) is empty in {env_id}'s scene: {what}; "
                            f"`bagbc inspect --env {env_id}` lists its actors and links")


def describe_matches(kinds: dict | None, limit: int | None = 6) -> str:
    """``{"actor": [...], "link": [...]}`` -> '1 actor (cube)', '15 links (panda_link0, ...)'."""
    if kinds is None:
        return "(not recorded)"
    parts = []
    for kind in ("actor", "link"):
        names = kinds.get(kind, [])
        if names:
            cut = limit is not None and len(names) > limit
            shown = ", ".join(names[:limit] if cut else names) + (", ..." if cut else "")
            parts.append(f"{len(names)} {kind}{'s' if len(names) != 1 else ''} ({shown})")
    return "; ".join(parts) or "nothing"


def groups_table(spec: GroupSpec, matches: dict | None, limit: int | None = 6) -> list[str]:
    """One line per mask (name, patterns, what it matched), then the background, the dropped, the ground."""
    width = max(12, *(len(n) for n in spec.names))
    pat_width = max(len(" ".join(p)) for p in spec.patterns + (spec.drop, ("(the rest)",)))
    masks = matches["masks"] if matches is not None else [None] * spec.num_groups
    lines = [f"  {name:<{width}} {' '.join(patterns):<{pat_width}}  {describe_matches(kinds, limit)}"
             for name, patterns, kinds in zip(spec.names, spec.patterns, masks)]
    if matches is not None:
        lines.append(f"  {'background':<{width}} {'(the rest)':<{pat_width}}  {describe_matches(matches['background'], limit)}")
    tail = f"  {describe_matches(matches['dropped'], limit)}" if matches is not None else ""
    lines.append(f"  {'dropped':<{width}} {' '.join(spec.drop) or '-':<{pat_width}}{tail}".rstrip())
    lines.append(f"  {'ground':<{width}} background points at or below z = {spec.ground_z:g} m are dropped too")
    return lines
