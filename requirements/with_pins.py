"""
Print a requirements file with some pins replaced: with_pins.py PINS FILE.

Used by `make test-noble`: lock.txt and top-level.in with Ubuntu 24.04's versions of the
packages that PINS lists. A pin whose package FILE does not name is an error, so that a
renamed or dropped package cannot silently leave the newer version in place.
"""

import re
import sys


def name_of(line):
    match = re.match(r'\s*([A-Za-z0-9_.\-]+)\s*==', line)
    return re.sub(r'[-_.]+', '-', match.group(1)).lower() if match else None


def main(pins_file, requirements_file):
    pins = {name_of(line): line.strip() for line in open(pins_file) if name_of(line)}
    out, used = [], set()
    for line in open(requirements_file):
        name = name_of(line)
        if name in pins:
            out.append(pins[name] + '\n')
            used.add(name)
        else:
            out.append(line)
    missing = set(pins) - used
    if missing:
        sys.exit(f'{requirements_file} does not name {", ".join(sorted(missing))}')
    sys.stdout.write(''.join(out))


if __name__ == '__main__':
    main(*sys.argv[1:3])
