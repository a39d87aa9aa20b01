#!/bin/sh
# Install the third-party tools the lab-interchange tests check our output against:
# pylsl (which carries the reference liblsl) and scipy in a Python venv at .ci/venv,
# and the BIDS validator from npm in .ci/node. Idempotent: safe to run repeatedly.
set -eu
cd "$(dirname "$0")"
if [ ! -x venv/bin/python ]; then
    python3 -m venv venv
fi
venv/bin/python -m pip install -q --disable-pip-version-check pylsl==1.18.6 scipy numpy
if [ ! -x node/node_modules/.bin/bids-validator ]; then
    mkdir -p node
    npm install --prefix node --no-audit --no-fund --loglevel=error bids-validator@1.15.0
fi
