"""Every reference in the pages resolves inside the project: each relative Markdown link of
README.md, doc/ and msg_docs/ names a file that exists (and, with #anchor, a heading of that
file), and nothing points outside the repository (the design is the project's own page)."""
import os
import re
import subprocess

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LINK = re.compile(r'\]\(([^)\s]+)\)')


def _pages() -> list[str]:
    files = subprocess.run(['git', 'ls-files', '*.md'], cwd=REPO_ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    return [f for f in files if f == 'README.md' or f.startswith(('doc/', 'msg_docs/'))]


def _anchors(path: str) -> set[str]:
    """GitHub's anchors of the headings of a Markdown file."""
    out = set()
    with open(path, encoding='utf-8') as stream:
        for line in stream:
            if line.startswith('#'):
                title = line.lstrip('#').strip().lower()
                title = re.sub(r'[^\w\- ]', '', title)
                out.add(title.replace(' ', '-'))
    return out


def _links(page: str):
    with open(os.path.join(REPO_ROOT, page), encoding='utf-8') as stream:
        text = stream.read()
    text = re.sub(r'```.*?```', '', text, flags=re.S)     # code blocks are not links
    return LINK.findall(text)


def test_pages_are_found():
    pages = _pages()
    assert 'README.md' in pages and 'doc/design.md' in pages and len(pages) >= 10


def test_every_relative_link_resolves():
    broken = []
    for page in _pages():
        for target in _links(page):
            if re.match(r'[a-z]+:', target):          # http:, https:, mailto:
                continue
            path, _, anchor = target.partition('#')
            full = os.path.normpath(os.path.join(REPO_ROOT, os.path.dirname(page), path)) \
                if path else os.path.join(REPO_ROOT, page)
            if not full.startswith(REPO_ROOT + os.sep) or not os.path.exists(full):
                broken.append(f'{page}: {target}')
            elif anchor and full.endswith('.md') and anchor not in _anchors(full):
                broken.append(f'{page}: {target} (no such heading)')
    assert broken == []


def test_nothing_cites_a_page_outside_the_project():
    tracked = subprocess.run(['git', 'grep', '-l', '-I', '-E', r'DESIGN\.md|\.\./shared/', '--',
                              '.', ':!test/test_doc_links.py'], cwd=REPO_ROOT,
                             capture_output=True, text=True).stdout.split()
    assert tracked == []
