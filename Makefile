# The README's two commands: `make demo` (the main job) and `make test`.
# The demo installs posejax alone; the tests add pytest, PyTorch (the
# reference the models and benchmarks are checked against) and ONNX.
VENV := .venv
PY := $(VENV)/bin/python
DEPS := pyproject.toml requirements.lock scripts/bootstrap.sh

.PHONY: demo test test-slow clean

$(VENV)/.installed-demo: $(DEPS)
	bash scripts/bootstrap.sh ""
	touch $@

$(VENV)/.installed-test: $(DEPS)
	bash scripts/bootstrap.sh test,bench,onnx
	touch $@

demo: $(VENV)/.installed-demo
	$(PY) -m posejax.demo --out runs/demo

test: $(VENV)/.installed-test
	$(PY) -m pytest -q -m "not slow"

test-slow: $(VENV)/.installed-test
	$(PY) -m pytest -q -m slow || [ $$? -eq 5 ]  # none marked slow is fine here

clean:
	rm -rf $(VENV) runs
