"""Typed errors for bad input to the readers and writers of ``g3t_ros.io``.

Every error a user can cause by pointing a tool at the wrong thing derives from
``InputError``, so command-line tools catch one type and print one line.
"""
from __future__ import annotations


class InputError(Exception):
    """Base class: the input (file, folder, bag, message) cannot be used as given."""


class SourceNotFoundError(InputError, FileNotFoundError):
    """A file or folder that was named, or that a format requires, does not exist."""


class TumFormatError(InputError):
    """A TUM RGB-D folder is unusable (e.g. rgb.txt holds no valid line)."""


class BagReadError(InputError):
    """A bag cannot be opened or read (truncated, unindexed, not a bag, corrupt chunk)."""


class MissingTopicsError(BagReadError):
    """A bag lacks a topic the reader needs; the message lists the topics it does have."""


class UnsupportedEncodingError(InputError, ValueError):
    """A sensor_msgs/Image encoding this package does not handle."""


class ImageDecodeError(InputError, ValueError):
    """Image bytes inconsistent with the stated size, step or encoding."""


class BagWriteError(InputError):
    """A bag cannot be written (e.g. the output exists already)."""


class MediaError(InputError, ValueError):
    """An image folder or video is unusable (no image in it, an unreadable image or video)."""
