"""Runs in the grader (root or the instructor): reading a Gradescope export's metadata.

A Gradescope export ("Export Submissions") holds one folder ``submission_<id>/`` per
submission and ``submission_metadata.yml``, Ruby's YAML dump of every submission::

    submission_123456:
      :submitters:
      - :name: Ada Lovelace
        :sid: '007'
        :email: ada@example.edu
      :created_at: 2026-12-01 10:00:00.000000000 +00:00

It is read with PyYAML's safe loader (no Python objects, no code), made stricter in two
ways (:class:`MetadataLoader`): a key that appears twice in one mapping is refused, naming
the key and its lines (PyYAML would silently keep the last, dropping a submission), and
plain scalars stay text (a sid ``007`` is not the number 7, a name ``No`` not False);
only ``~``/``null``/an empty value is None; a tag it does not know (``!ruby/object:...``)
gives its plain data. Quoted, folded and block scalars are YAML's own.
"""
import yaml

NAME = "submission_metadata.yml"
PREFIX = "submission_"
MAX_BYTES = 64 << 20                 # a class of thousands is a few MB


class MetadataError(ValueError):
    """``submission_metadata.yml`` cannot be read as an export's metadata; one line."""


_NULL = "tag:yaml.org,2002:null"


class MetadataLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing duplicate keys and keeping plain scalars as text."""

    yaml_implicit_resolvers = {
        first: [(tag, regexp) for tag, regexp in resolvers if tag == _NULL]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
            seen = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    first = seen.get(key)
                    seen[key] = line
                except TypeError:
                    raise MetadataError(f"line {line}: a key that is not a plain value") \
                        from None
                if first is not None:
                    raise MetadataError(f"the key {str(key)!r} appears twice (lines {first} "
                                        f"and {line}): refused")
        return super().construct_mapping(node, deep)

    def construct_untagged(self, node):
        """A node with a tag the safe loader does not know (Ruby's ``!ruby/...``, Python's
        ``!!python/...``): its plain data, never an object."""
        if isinstance(node, yaml.MappingNode):
            return self.construct_mapping(node, deep=True)
        if isinstance(node, yaml.SequenceNode):
            return self.construct_sequence(node, deep=True)
        return self.construct_scalar(node)


MetadataLoader.add_constructor(None, MetadataLoader.construct_untagged)


def parse(text, name=NAME):
    """The metadata as a dict ``{"submission_<id>": entry}``; :class:`MetadataError` (one
    line naming the file and, where YAML says, the line) for anything else."""
    try:
        data = yaml.load(text, Loader=MetadataLoader)
    except MetadataError as exc:
        raise MetadataError(f"{name}: {exc}") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise MetadataError(f"{name}{where}: {exc.problem or exc.context} (not YAML)") from None
    except (yaml.YAMLError, RecursionError, ValueError) as exc:
        raise MetadataError(f"{name}: not YAML ({type(exc).__name__})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise MetadataError(f"{name}: expected a mapping of submissions at the top")
    for key in data:
        if not isinstance(key, str) or not key.startswith(PREFIX) or key == PREFIX:
            raise MetadataError(f"{name}: {str(key)[:80]!r} is not a submission_<id> entry")
    return data


def read(path):
    """:func:`parse` of the file ``path`` (UTF-8, at most :data:`MAX_BYTES`)."""
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_BYTES + 1)
    except OSError as exc:
        raise MetadataError(f"{path} cannot be read ({exc.strerror})") from None
    if len(data) > MAX_BYTES:
        raise MetadataError(f"{path} is larger than {MAX_BYTES >> 20} MiB")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MetadataError(f"{path} is not UTF-8 (byte {exc.start})") from None
    return parse(text, path.name if hasattr(path, "name") else str(path))


def _field(person, name):
    """``person[':name']`` (Ruby's symbol) or ``person['name']``, as text ('' if absent)."""
    for key in (":" + name, name):
        value = person.get(key)
        if value is not None:
            return str(value)
    return ""


def submitters(entry):
    """``[(name, email, sid), ...]`` of one submission's entry (its group's members)."""
    if not isinstance(entry, dict):
        return []
    people = entry.get(":submitters", entry.get("submitters")) or []
    if not isinstance(people, list):
        return []
    return [(_field(p, "name"), _field(p, "email"), _field(p, "sid"))
            for p in people if isinstance(p, dict)]
