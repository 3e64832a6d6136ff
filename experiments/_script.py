"""What the experiments/ scripts share: argparse whose error is one line ('prog: error: ...') and exit 2."""

import argparse
import sys


class ScriptParser(argparse.ArgumentParser):
  def error(self, message):
    print(f"{self.prog}: error: {message}", file=sys.stderr)
    raise SystemExit(2)
