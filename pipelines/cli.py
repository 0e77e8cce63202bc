"""The ``swapf`` command line: one subcommand per job.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and ``main(args) -> int``;
modules are imported only when their subcommand runs, so ``swapf --help`` stays fast and a missing
optional dependency (torch for ``train``) only affects the commands that need it.
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import re
import sys
import warnings
from pathlib import Path

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": ("pipelines.synth.cli", "generate synthetic cities, flights, training sets; convert Dubai tiles"),
    "localize": ("localize.cli", "localize a flight (label frames + telemetry) on a semantic map with SWA-PF"),
    "auv-sim": ("localize.auv.cli", "Monte Carlo comparison of the object-level semantic PF and the geometric PF"),
    "train": ("seg.cli_train", "train a segmentation model from a YAML config"),
    "evaluate": ("seg.cli_evaluate", "evaluate a checkpoint on a dataset (per-class IoU, confusion matrix)"),
    "export-onnx": ("seg.cli_export", "export a checkpoint to ONNX and check it against PyTorch"),
    "segment-video": ("pipelines.segment_video", "turn a flight video into per-frame label maps"),
    "segment-map": ("pipelines.segment_map", "turn a large satellite image into a semantic map"),
    "run": ("pipelines.run", "run the end-to-end pipeline from a config"),
    "demo": ("pipelines.demo", "the end-to-end demo on the Dubai tile 8 map"),
}


#: commands that run torch and not the localizer's numba loops
TORCH_ONLY = ("train", "evaluate", "export-onnx", "segment-video", "segment-map")


#: top-level module -> the extra that installs it (pyproject.toml's optional-dependencies)
EXTRAS: dict[str, str] = {
    m: "seg" for m in ("torch", "torchvision", "segmentation_models_pytorch", "transformers", "lightning",
                       "torchmetrics", "albumentations", "safetensors", "onnx", "onnxruntime", "tensorboard")
} | {"rasterio": "geo", "pyproj": "geo"}


def _missing_extra(e: ModuleNotFoundError) -> str | None:
    """The install hint for a dependency of an extra that is not installed, else None."""
    top = (e.name or "").split(".")[0]
    extra = EXTRAS.get(top)
    if extra is None:
        return None
    hint = f"needs the '{extra}' extra ({top} is not installed): pip install -e '.[{extra}]'"
    if extra == "seg":
        hint += " (torch first: pip install torch==2.14.1 torchvision==0.29.1)"
    return hint


def _missing_extra_exit(command: str, e: ModuleNotFoundError) -> int:
    """Exit code 2 with the install hint for an extra's missing module; anything else is re-raised."""
    hint = _missing_extra(e)
    if hint is None:
        raise e
    print(f"swapf {command}: {hint}", file=sys.stderr)
    return 2


def _available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The module docstring as written, and each option's default where its help does not state one
    (flags and options without a default say nothing)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        h = action.help or ""
        d = action.default
        if (not action.option_strings or "default" in h or d is None or d is False or d is argparse.SUPPRESS
                or (isinstance(d, list) and not d) or isinstance(action, argparse._VersionAction)):
            return h
        return f"{h} (default: %(default)s)" if h else "(default: %(default)s)"


def plain_text(doc: str) -> str:
    """A module docstring as --help shows it: reStructuredText roles and literals (``:mod:`x```,
    double backquotes, ``Example::``) as plain text."""
    import re

    doc = re.sub(r":(?:mod|func|class|meth|data|attr|obj):`~?([^`]+)`", r"\1", doc)
    doc = re.sub(r"``([^`]+)``", r"\1", doc)
    return re.sub(r"::$", ":", doc, flags=re.M)


def _version() -> str:
    """The installed package's version, else pyproject.toml's (a checkout run without installing)."""
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("swapf")
    except PackageNotFoundError:
        import re
        from pathlib import Path

        text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text(encoding="utf-8")
        m = re.search(r'^version\s*=\s*"([^"]+)"', text, re.M)
        return m.group(1) if m else "unknown"


_NEGATIVE = re.compile(r"-\.?\d")


def join_negative_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``--opt -122.4,37.8`` as ``--opt=-122.4,37.8`` for options taking one value.

    argparse reads a value that starts with ``-`` and is not a plain number (a west longitude in
    ``--start-lonlat -122.4,37.8``) as an option, and fails with "expected one argument"."""
    one = {s for a in parser._actions if isinstance(a, argparse._StoreAction) and a.nargs is None
           for s in a.option_strings if s.startswith("--")}
    longs = [s for a in parser._actions for s in a.option_strings if s.startswith("--")]

    def takes_one(tok: str) -> bool:  # the option itself, or an abbreviation argparse resolves to it
        if tok in one:
            return True
        hits = [s for s in longs if s.startswith(tok)] if tok.startswith("--") and len(tok) > 2 else []
        return len(hits) == 1 and hits[0] in one

    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] == "--":  # the rest are positional, as argparse reads them
            return out + argv[i:]
        if takes_one(argv[i]) and i + 1 < len(argv) and _NEGATIVE.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swapf",
        description="GNSS-denied localization by semantics: segmentation, inference and the SWA-PF particle filter.",
    )
    parser.add_argument("--version", action="version", version=f"swapf {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        if not _available(module):
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        # arguments are added lazily in main() so that --help of the top level imports nothing heavy
    return parser


_OWN = tuple(str(Path(__file__).resolve().parent.parent / d) + os.sep for d in ("localize", "pipelines", "seg"))
_plain_format = warnings.formatwarning  # Python's, whatever main() sets


def _format_warning(message, category, filename, lineno, line=None) -> str:
    """swapf's own warnings (UserWarnings raised in its code) as one ``warning: ...`` line, as its other
    messages (no source path and code line: the message names the file and the setting); numpy's
    RuntimeWarnings, deprecations and other packages' warnings keep Python's format."""
    if issubclass(category, UserWarning) and str(Path(filename).resolve()).startswith(_OWN):
        return f"warning: {message}\n"
    return _plain_format(message, category, filename, lineno, line)


def main(argv: list[str] | None = None) -> int:
    for stream in (sys.stdout, sys.stderr):
        # a path the console's encoding lacks (cp1252 on Windows, a C locale, a pipe) printed at the end would
        # turn a finished run into an error: such characters are printed escaped instead
        try:
            stream.reconfigure(errors="backslashreplace")
        except (AttributeError, ValueError, io.UnsupportedOperation):  # not a text stream that can
            pass
    previous, warnings.formatwarning = warnings.formatwarning, _format_warning
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C while torch or a command's module still loads: one line too
        print("swapf: interrupted", file=sys.stderr)
        return 130
    finally:  # a caller's own format again (tests, a script calling main)
        warnings.formatwarning = previous


def _main(argv: list[str] | None) -> int:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
    # OpenCV's own log lines (e.g. "[ WARN:0@0.9] global cap.cpp ..." before swapf's error for a file
    # that is not a video) only repeat, less clearly, what swapf reports
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if argv and argv[0] in COMMANDS and _available(COMMANDS[argv[0]][0]):
        name = argv[0]
        if name in TORCH_ONLY:
            # OpenMP (one runtime, shared by torch and numba) reads its wait policy when it loads:
            # loading it with torch first keeps its default short spin-wait, which suits torch's
            # back-to-back parallel ops; importing localize first would make it wait passively (see
            # localize/__init__.py), which suits numba's loops in the localizer commands
            try:
                import torch  # noqa: F401
            except ImportError:  # the command's own import then says what is missing
                pass
        try:
            mod = importlib.import_module(COMMANDS[name][0])
        except ModuleNotFoundError as e:
            return _missing_extra_exit(name, e)
        p = argparse.ArgumentParser(
            prog=f"swapf {name}", description=plain_text((mod.__doc__ or COMMANDS[name][1]).strip()),
            formatter_class=HelpFormatter,
        )
        mod.add_arguments(p)
        rest = join_negative_values(p, argv[1:])
        try:  # options and key=value overrides in any order (`run=x --no-progress out_dir=y`)
            args = p.parse_intermixed_args(rest)
        except TypeError:  # commands with sub-commands (synth) cannot intermix
            args = p.parse_args(rest)
        try:
            return int(mod.main(args) or 0)
        except ModuleNotFoundError as e:  # an extra's module imported late (e.g. GeoJSON output)
            return _missing_extra_exit(name, e)
        except (ValueError, OSError) as e:
            # FormatError, ConfigError, MappingError are ValueErrors whose message names file and field;
            # OSErrors (an --out that is a file, a folder without write permission, a full disk) name the path
            sub = getattr(args, "synth_command", None)  # `swapf synth city: error:`, as argparse says it
            print(f"swapf {name}{' ' + sub if sub else ''}: error: {e}", file=sys.stderr)
            return 2
        except MemoryError as e:  # a size or count far beyond this machine (numpy's allocation error)
            print(f"swapf {name}: error: not enough memory ({e}); expected sizes and counts (particles, image or "
                  "tile sizes) this machine can hold", file=sys.stderr)
            return 2
        except KeyboardInterrupt as e:  # Ctrl-C: one line, not a traceback; outputs are written atomically and
            # the long jobs (train, segment-video, run) resume where they stopped
            print(f"swapf {name}: interrupted" + (f"; {e}" if str(e) else ""), file=sys.stderr)
            return 130
    args = parser.parse_args(argv)
    parser.print_help()
    return 0 if args.command is None else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
