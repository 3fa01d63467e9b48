from __future__ import annotations

import argparse

import pytest

from trtm_bench.cli import main


def test_generate_command(tmp_path, capsys):
    out = tmp_path / "drop"
    assert main(["generate", "--tier", "drop", "--count", "2", "--out", str(out), "--shard-size", "2",
                 "--template", "smaller_square"]) == 0
    assert "2 samples in 1 shards" in capsys.readouterr().out
    assert (out / "manifest.json").exists()


def test_stats_command_writes_json_and_markdown(tmp_path, capsys):
    out = tmp_path / "set" / "drop"
    assert main(["generate", "--tier", "drop", "--count", "2", "--out", str(out), "--shard-size", "2",
                 "--template", "smaller_square"]) == 0
    capsys.readouterr()
    assert main(["stats", str(tmp_path / "set"), "--json", str(tmp_path / "s.json"), "--md", str(tmp_path / "s.md")]) == 0
    assert "| drop | 2 |" in capsys.readouterr().out
    assert (tmp_path / "s.md").read_text().startswith("| source | n |")
    assert '"drop"' in (tmp_path / "s.json").read_text()


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(SystemExit):
        main(["generate", "--tier", "drop", "--count", "2", "--out", str(tmp_path), "--shard", "3/2"])
    with pytest.raises(SystemExit):
        main(["bench", "sim", "--batch", "0"])


def test_every_verb_documents_its_options_and_shows_an_example_that_parses():
    import shlex

    from trtm_bench.cli import build_parser, verb_parsers

    parser = build_parser()
    verbs = list(verb_parsers(parser))
    assert len(verbs) > 25
    for path, p in verbs:
        verb = " ".join(path)
        bare = [a.option_strings or [a.dest] for a in p._actions
                if not isinstance(a, argparse._HelpAction) and not a.help]
        assert not bare, f"trtm-bench {verb}: options without help {bare}"
        assert p.epilog and p.epilog.startswith(f"example: trtm-bench {verb} "), f"trtm-bench {verb}: no example"
        words = shlex.split(p.epilog[len("example: "):])[1:]
        args = parser.parse_args(words)
        assert args.func is not None, verb
