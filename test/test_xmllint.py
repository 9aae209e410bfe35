# Copyright 2026 cdpm_twin developers
# Licensed under the Apache License, Version 2.0 (see package.xml)
"""ament_xmllint over the package's XML (package.xml, the launch file, the Fast DDS
profile), as `ros2 pkg create` sets it up (test_xmllint.py). ament_xmllint runs the
`xmllint` program (rosdep key libxml2-utils, not a Python package): without it that test
is skipped, and every XML file is still checked to be well-formed here. With it, package.xml
is validated against the schema its xml-model line names, which xmllint loads from
download.ros.org: on a machine without that network (CI here) the test fails for that alone,
so CI does not install xmllint."""
import glob
import os
import shutil
import xml.etree.ElementTree as ET

import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
XML_FILES = sorted([os.path.join(REPO_ROOT, 'package.xml')]
                   + glob.glob(os.path.join(REPO_ROOT, 'launch', '*.xml'))
                   + glob.glob(os.path.join(REPO_ROOT, 'params', '*.xml')))


@pytest.mark.linter
@pytest.mark.xmllint
@pytest.mark.skipif(shutil.which('xmllint') is None,
                    reason="needs the 'xmllint' program (apt libxml2-utils)")
def test_xmllint():
    from ament_xmllint.main import main
    rc = main(argv=XML_FILES)
    assert rc == 0, 'Found errors'


@pytest.mark.linter
@pytest.mark.xmllint
@pytest.mark.parametrize('path', XML_FILES, ids=os.path.basename)
def test_xml_is_well_formed(path):
    root = ET.parse(path).getroot()
    assert root.tag.rsplit('}', 1)[-1] in ('package', 'launch', 'profiles', 'dds')
