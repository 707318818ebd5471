#!/usr/bin/python3
"""The documentation against the code: every key of config/default.json has a row in
docs/configuration.md (and no row names a key that is gone) giving its default and the range or
choices core/src/config.cpp validates it by; every route of server/routes.cpp
has a section in docs/api.md with an example (and no section a route that is gone); the --help of
terragrid-server, terragrid-eval and terragrid-sim lists every option their argument parsers
accept; no file of the repository points at design files outside it. (That every key of
config/default.json is parsed and validated by core/src/config.cpp, and no other: the core test
Config.EveryDefaultKeyIsParsedAndValidated.)

  /usr/bin/python3 tests/docs/test_docs.py --source . --bin build/bin
"""

import argparse
import json
import os
import re
import subprocess
import sys
import unittest

OPTS = None


def strip_comments(text):
    # // comments outside strings (the loader allows them).
    out = []
    for line in text.splitlines():
        in_string = False
        for i, ch in enumerate(line):
            if ch == '"' and (i == 0 or line[i - 1] != "\\"):
                in_string = not in_string
            if not in_string and line[i:i + 2] == "//":
                line = line[:i]
                break
        out.append(line)
    return "\n".join(out)


def dotted_keys(obj, prefix=""):
    for k, v in obj.items():
        if isinstance(v, dict):
            yield from dotted_keys(v, prefix + k + ".")
        else:
            yield prefix + k


class ConfigurationTableTest(unittest.TestCase):
    def test_every_default_key_has_a_row_and_every_row_a_key(self):
        keys = set(dotted_keys(default_keys()))
        with open(os.path.join(OPTS.source, "docs", "configuration.md")) as f:
            rows = set(re.findall(r"^\| `([a-z0-9_]+\.[a-z0-9_.]+)` \|", f.read(), re.M))
        self.assertGreater(len(keys), 40)
        self.assertEqual(sorted(keys - rows), [],
                         "keys of config/default.json without a row in docs/configuration.md")
        self.assertEqual(sorted(rows - keys), [],
                         "rows of docs/configuration.md for keys not in config/default.json")


def default_keys():
    with open(os.path.join(OPTS.source, "config", "default.json")) as f:
        return json.loads(strip_comments(f.read()))


# One entry of paramsOf() in core/src/config.cpp: {"key", &target, min, max, {choices}}.
PARAM = re.compile(r'^\s*\{"([a-z0-9_.]+)", &[^,]+, ([^,]+), ([^,]+), \{([^}]*)\}\},', re.M)


def config_table():
    """{key: (min, max, [choices])}: the table config.cpp parses and validates every key by."""
    with open(os.path.join(OPTS.source, "core", "src", "config.cpp")) as f:
        text = f.read()
    return {m.group(1): (float(m.group(2)), float(m.group(3)),
                         re.findall(r'"([^"]*)"', m.group(4))) for m in PARAM.finditer(text)}


def configuration_rows():
    """{key: (default text, range text)} of the rows of docs/configuration.md."""
    with open(os.path.join(OPTS.source, "docs", "configuration.md")) as f:
        rows = re.findall(r"^\| `([a-z0-9_]+\.[a-z0-9_.]+)` \| `([^`]*)` \| ([^|]*) \|", f.read(),
                          re.M)
    return {k: (d, r.strip()) for k, d, r in rows}


def number(text):
    return float(text.replace("\u2212", "-"))


def documented_range(text):
    """(min, max) of a range column: "a … b" (then any note) or "±a"; None for no range."""
    m = re.match(r"([-\u2212]?[0-9.e+-]+) … ([-\u2212]?[0-9.e+-]+)", text)
    if m:
        return number(m.group(1)), number(m.group(2))
    m = re.match(r"±([0-9.e+-]+)", text)
    if m:
        return -number(m.group(1)), number(m.group(1))
    return None


class ConfigurationValuesTest(unittest.TestCase):
    def test_every_row_gives_the_default_and_the_range_the_code_has(self):
        defaults = default_keys()
        table = config_table()
        rows = configuration_rows()
        self.assertGreater(len(rows), 40)
        wrong = []
        for key, (default_text, range_text) in sorted(rows.items()):
            value = defaults
            for part in key.split("."):
                value = value[part]
            try:
                documented = json.loads(default_text)
            except ValueError:
                documented = default_text
            if documented != value or type(documented) is not type(value) and \
                    not isinstance(value, float):
                wrong.append("%s: default %s documented, %s in config/default.json"
                             % (key, default_text, json.dumps(value)))
            low, high, choices = table[key]
            if isinstance(value, bool):
                continue
            if isinstance(value, str):
                # The choices a string key takes, listed (free text: nothing to compare).
                listed = re.findall(r'"([^"]*)"', range_text) if choices else []
                if sorted(listed) != sorted(choices):
                    wrong.append("%s: choices %s documented, %s in config.cpp"
                                 % (key, listed, choices))
                continue
            if documented_range(range_text) != (low, high):
                wrong.append("%s: range '%s' documented, [%g, %g] in config.cpp"
                             % (key, range_text, low, high))
        self.assertEqual(wrong, [])


def api_sections():
    """Every `METHOD /path` named in a ### heading of docs/api.md (prefix /api/v1 implied), and
    every /path named there as "(also `/path`)" (the same route without the prefix)."""
    with open(os.path.join(OPTS.source, "docs", "api.md")) as f:
        headings = re.findall(r"^### (.*)$", f.read(), re.M)
    routes = set()
    for h in headings:
        for method, path in re.findall(r"`(GET|POST) (/[^`?]*)(?:\?[^`]*)?`", h):
            routes.add((method, "/api/v1" + path))
        for method_path in re.findall(r"\(also `(/[^`]*)`\)", h):
            for method, _ in re.findall(r"`(GET|POST) (/[^`]*)`", h):
                routes.add((method, method_path))
    return routes


def code_routes():
    """(METHOD, path) of every entry of kRoutes in server/routes.cpp, regex captures written as
    the {z}/{x}/{y} of the docs."""
    with open(os.path.join(OPTS.source, "server", "routes.cpp")) as f:
        text = f.read()
    table = text[text.index("const Route kRoutes[] = {"):]
    table = table[:table.index("\n};")]
    out = set()
    for method, raw, plain in re.findall(r'\{"(GET|POST)", (?:R"\((.*?)\)"|"([^"]*)")', table):
        path = raw or plain
        if raw:
            names = iter(("{z}", "{x}", "{y}"))
            path = re.sub(r"\([^)]*\)", lambda _: next(names), path).replace("\\.", ".")
        out.add((method, path))
    return out


class ApiSectionsTest(unittest.TestCase):
    def test_every_route_section_has_an_example(self):
        with open(os.path.join(OPTS.source, "docs", "api.md")) as f:
            parts = re.split(r"^(### .*)$", f.read(), flags=re.M)
        bare = [h for h, body in zip(parts[1::2], parts[2::2])
                if re.search(r"`(GET|POST) /", h) and "```" not in body and "Example:" not in body]
        self.assertEqual(bare, [], "route sections of docs/api.md without an example answer")


    def test_every_route_has_a_section_and_every_section_a_route(self):
        code, docs = code_routes(), api_sections()
        self.assertGreater(len(code), 20)
        self.assertEqual(sorted(code - docs), [],
                         "routes of server/routes.cpp without a section in docs/api.md")
        self.assertEqual(sorted(docs - code), [],
                         "sections of docs/api.md for routes server/routes.cpp does not have")


class HelpTest(unittest.TestCase):
    PROGRAMS = {
        "terragrid-server": "server/main.cpp",
        "terragrid-eval": "tools/eval/main.cpp",
        "terragrid-sim": "tools/sim/main.cpp",
    }

    def test_help_lists_every_option_the_parser_accepts(self):
        for program, source in self.PROGRAMS.items():
            with open(os.path.join(OPTS.source, source)) as f:
                accepted = set(re.findall(r'== "(--[a-z][a-z-]*)"', f.read()))
            self.assertGreater(len(accepted), 2, source)
            p = subprocess.run([os.path.join(OPTS.bin, program), "--help"], capture_output=True,
                               text=True, timeout=60)
            self.assertEqual(p.returncode, 0, program)
            listed = set(re.findall(r"(--[a-z][a-z-]*)", p.stdout))
            self.assertEqual(sorted(accepted - listed), [], "%s --help lacks" % program)


class NoOutsidePointersTest(unittest.TestCase):
    def test_no_file_points_at_the_design_folder_outside_the_repository(self):
        files = subprocess.run(["git", "-C", OPTS.source, "ls-files"], capture_output=True,
                               text=True, check=True).stdout.split()
        offenders = []
        for name in files:
            path = os.path.join(OPTS.source, name)
            if not os.path.isfile(path) or name.startswith("tests/docs/"):
                continue
            try:
                with open(path, encoding="utf-8") as f:
                    text = f.read()
            except (UnicodeDecodeError, OSError):
                continue
            if re.search(r"shared/design|(ALGORITHM|ARCHITECTURE|STYLE)\.md", text):
                offenders.append(name)
        self.assertEqual(offenders, [])


def main():
    global OPTS
    p = argparse.ArgumentParser()
    p.add_argument("--source", required=True)
    p.add_argument("--bin", required=True)
    OPTS, _ = p.parse_known_args()
    result = unittest.TextTestRunner(verbosity=2).run(
        unittest.defaultTestLoader.loadTestsFromModule(sys.modules[__name__]))
    return 0 if result.wasSuccessful() else 1


if __name__ == "__main__":
    sys.exit(main())
