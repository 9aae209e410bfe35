# Copyright 2026 cdpm_twin developers
# Licensed under the Apache License, Version 2.0 (see package.xml)
"""The package's license policy, in place of ament_copyright (not on PyPI): the license is
declared once, Apache-2.0, in package.xml and setup.py (they agree); source files need no
header of their own, and a file that has a copyright or license header names the Apache
License 2.0 (no code under another license comes in unnoticed)."""
import os
import re
import xml.etree.ElementTree as ET

import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LICENSE = 'Apache-2.0'
SOURCE_DIRS = ('cdpm_twin', 'test', 'launch', 'params', 'rviz', '.ci')
SOURCE_ENDINGS = ('.py', '.xml', '.yaml', '.rviz', '.sh')
HEADER_LINES = 15      # a header is in the first lines of a file
LICENSE_WORDS = re.compile(r'copyright|licen[cs]ed|spdx-license-identifier|\bgpl\b',
                           re.IGNORECASE)
APACHE = re.compile(r'apache(-| license,? version )2\.0', re.IGNORECASE)


def is_foreign_header(head) -> bool:
    """Whether the first lines `head` of a file have a license header that is not Apache 2.0
    (comment lines only: a docstring that talks about licences is not a header)."""
    header = [line for line in head if line.lstrip().startswith(('#', '<!--', '//'))]
    return (any(LICENSE_WORDS.search(line) for line in header)
            and not any(APACHE.search(line) for line in header))


def source_files():
    for folder in SOURCE_DIRS:
        for root, _dirs, files in os.walk(os.path.join(REPO_ROOT, folder)):
            for name in files:
                if name.endswith(SOURCE_ENDINGS):
                    yield os.path.join(root, name)
    yield os.path.join(REPO_ROOT, 'setup.py')


@pytest.mark.linter
@pytest.mark.copyright
def test_package_xml_and_setup_py_declare_the_same_license():
    declared = [e.text for e in ET.parse(os.path.join(REPO_ROOT, 'package.xml')).iter('license')]
    assert declared == [LICENSE]
    with open(os.path.join(REPO_ROOT, 'setup.py'), encoding='utf-8') as handle:
        assert f"license='{LICENSE}'" in handle.read()


@pytest.mark.linter
@pytest.mark.copyright
def test_every_license_header_is_apache_2():
    foreign = []
    files = list(source_files())
    assert len(files) > 50
    for path in files:
        with open(path, encoding='utf-8', errors='replace') as handle:
            head = [next(handle, '') for _ in range(HEADER_LINES)]
        if is_foreign_header(head):
            foreign.append(os.path.relpath(path, REPO_ROOT))
    assert foreign == [], f'license headers other than {LICENSE}: {foreign}'


def test_the_header_check_finds_a_foreign_header():
    """The check above can fail: a GPL header is found, an Apache one passes."""
    gpl = '# Copyright 2020 Someone\n# SPDX-License-Identifier: GPL-3.0-only\n'
    apache = '# Copyright 2026 cdpm_twin developers\n# Licensed under the Apache License, ' \
             'Version 2.0\n'
    assert is_foreign_header(gpl.splitlines())
    assert not is_foreign_header(apache.splitlines())
    assert not is_foreign_header(['"""Mentions the GPL in a docstring."""'])
