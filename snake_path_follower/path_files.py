"""
Paths from files and built-in scenarios, as N x 3 arrays in metres (no ROS).

File formats (points in the planner's frame, metres, first point at the entry point):
- CSV: three columns x, y, z per line; an optional header line; `#` starts a comment.
- YAML: a mapping with `points: [[x, y, z], ...]` (or a bare list of points).
Files with two columns are read as x, y on the plane z = 0.
"""

import csv
import os

import numpy as np
from snake_path_follower.core import scenarios
import yaml


class PathFileError(ValueError):
    """A path file that cannot be read, or a scenario name that does not exist."""


def scenario_names():
    """Names of the built-in scenarios, as the `scenario` parameter accepts them."""
    return sorted(scenarios.SCENARIOS)


def scenario_points(name):
    """Return the dense ideal curve of a built-in scenario (N x 3, m)."""
    try:
        make = scenarios.SCENARIOS[name]
    except KeyError:
        raise PathFileError(
            f'unknown scenario {name!r}; choose one of {", ".join(scenario_names())}') from None
    return np.array(make().points)


def load_points(filename):
    """Read a CSV or YAML file of points; raise PathFileError with the reason if it fails."""
    if not os.path.isfile(filename):
        raise PathFileError(f'path file {filename!r} does not exist')
    try:
        with open(filename) as stream:
            text = stream.read()
    except OSError as error:
        raise PathFileError(f'cannot read path file {filename!r}: {error.strerror}') from None
    if filename.endswith(('.yaml', '.yml')):
        rows = _yaml_rows(text, filename)
    else:
        rows = _csv_rows(text, filename)
    return _as_points(rows, filename)


def _yaml_rows(text, filename):
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise PathFileError(f'{filename}: not valid YAML ({error})') from None
    if isinstance(data, dict):
        data = data.get('points')
    if not isinstance(data, list):
        raise PathFileError(f'{filename}: expected `points: [[x, y, z], ...]`')
    return data


def _csv_rows(text, filename):
    rows = []
    for number, row in enumerate(csv.reader(text.splitlines()), start=1):
        row = [cell.strip() for cell in row]
        if not row or not row[0] or row[0].startswith('#'):
            continue
        try:
            rows.append([float(cell) for cell in row if cell])
        except ValueError:
            if rows:  # only the first data line may be a header
                raise PathFileError(
                    f'{filename}:{number}: not a number in {",".join(row)!r}') from None
    return rows


def _as_points(rows, filename):
    widths = {len(row) if isinstance(row, (list, tuple)) else -1 for row in rows}
    if not rows:
        raise PathFileError(f'{filename}: no points')
    if len(widths) != 1 or widths.pop() not in (2, 3):
        raise PathFileError(f'{filename}: every point needs 2 (x, y) or 3 (x, y, z) numbers')
    try:
        points = np.array(rows, dtype=float)
    except (TypeError, ValueError):
        raise PathFileError(f'{filename}: points must be numbers') from None
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    return points
