"""mkdocs hooks: the README's figures on the site. The pages include README sections, whose images live in
benchmarks/results/ (outside docs/): the PNGs there are added to the site under results/, and the included image
links rewritten to point at them."""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]


def on_files(files, config):
    src = ROOT / "benchmarks"
    for png in sorted((src / "results").rglob("*.png")):
        files.append(File(str(png.relative_to(src)), src_dir=str(src), dest_dir=config["site_dir"],
                          use_directory_urls=config["use_directory_urls"]))
    return files


def on_page_content(html, page, config, files):
    # after the snippets are expanded (they are a markdown preprocessor: the included links exist only in the HTML)
    up = "../" * (page.url.count("/"))
    return html.replace('src="benchmarks/results/', f'src="{up}results/').replace(
        'href="benchmarks/results/', f'href="{up}results/')
