import sys
from pathlib import Path

# The fake line domain lives next to the LLM tests; share it.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "llm"))
