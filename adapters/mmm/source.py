"""MMM XML files read for the adapter: size-checked bytes through the hardened parser of
`animgan.formats.mmm_xml`, every refusal raised as one `AdapterError` naming the file."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

from animgan.adapters.base import AdapterError, Source, read_bytes_checked, read_source
from animgan.formats import mmm_xml
from animgan.formats.mmm_xml import MAX_XML_BYTES, MmmFormatError, MmmMotion, MmmXmlError, parse_motion


def parse_xml(path: str | os.PathLike, limit: int = MAX_XML_BYTES) -> ET.Element:
    """The root element of an XML file, refusing DTDs, entities and external references."""
    return parse_xml_bytes(read_bytes_checked(path, limit, " for XML"), path)


def parse_xml_bytes(
    data: bytes, path: str | os.PathLike = "<bytes>", scan: bool = True, use_defused: bool = True
) -> ET.Element:
    """`animgan.formats.mmm_xml.parse_xml_bytes` (its two guards, each can be switched off for
    its test), a refusal raised as `AdapterError(path, reason)`."""
    try:
        return mmm_xml.parse_xml_bytes(data, scan=scan, use_defused=use_defused)
    except MmmXmlError as e:
        raise AdapterError(path, str(e)) from None


def read(path: str | os.PathLike) -> MmmMotion:
    return parse_source(read_source(path, MAX_XML_BYTES, " for XML"))


def parse_source(src: Source) -> MmmMotion:
    try:
        return parse_motion(parse_xml_bytes(src.data, src.path))
    except MmmFormatError as e:
        raise AdapterError(src.path, f"MMM: {e}") from None
