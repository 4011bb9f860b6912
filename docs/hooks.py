"""mkdocs hooks: the figures of the results on the site. The pages' images live in benchmarks/results/ (outside
docs/, linked as ../benchmarks/results/ so that the pages read on the forge too): the PNGs there are added to the
site under results/, and the image links rewritten to point at them."""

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
    # in the HTML (after the snippets are expanded: an included page's links exist only there)
    up = "../" * (page.url.count("/"))
    for attr in ("src", "href"):
        for prefix in ("../benchmarks/results/", "benchmarks/results/"):
            html = html.replace(f'{attr}="{prefix}', f'{attr}="{up}results/')
    return html
