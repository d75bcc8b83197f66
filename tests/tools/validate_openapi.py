#!/usr/bin/env python3
"""Validates the REST port's OpenAPI description (build/<preset>/openapi.json, written by
`astrocal-server --openapi`) against the OpenAPI 3.0 specification's schema, with an independent validator:
Python's openapi-spec-validator when python3 has it (this image does), else the npm package
@seriousme/openapi-schema-validator that deploy/install-deps.sh installs under /usr/local/lib/astrocal-tools
when python3 has not. Copies of the description with one fault put in (an operation without its answers, a
parameter "in" the body as OpenAPI 2.0 had it) must be refused, so that a validator that accepts everything
fails this test.

Usage: validate_openapi.py build/release/openapi.json
Exit 0 when the description is valid and the faulty copies are refused; 1 otherwise, saying why."""

import copy
import json
import os
import subprocess
import sys
import tempfile

NODE_VALIDATOR = os.environ.get("ASTROCAL_NODE_VALIDATOR", "/usr/local/lib/astrocal-tools/node_modules/@seriousme/openapi-schema-validator/index.js")


def python_validator():
    try:
        from openapi_spec_validator import validate  # noqa: F401
    except ImportError:
        return None

    def check(doc):
        try:
            validate(doc)
            return None
        except Exception as e:  # the validator's own error types differ between versions
            return str(e).splitlines()[0]

    return "openapi-spec-validator (python3)", check


def node_validator():
    if not os.path.exists(NODE_VALIDATOR):
        return None

    def check(doc):
        with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
            json.dump(doc, f)
        script = (f"const {{ Validator }} = await import({json.dumps(NODE_VALIDATOR)});"
                  "const r = await new Validator().validate(process.argv[1]);"
                  "if (!r.valid) console.log(JSON.stringify(r.errors).slice(0, 400));"
                  "process.exit(r.valid ? 0 : 1);")
        try:
            run = subprocess.run(["node", "--input-type=module", "-e", script, f.name],
                                 capture_output=True, text=True, timeout=120)
        finally:
            os.unlink(f.name)
        return None if run.returncode == 0 else (run.stdout + run.stderr).strip() or "refused"

    return "@seriousme/openapi-schema-validator (node)", check


def main():
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    with open(sys.argv[1], encoding="utf-8") as f:
        doc = json.load(f)
    validator = python_validator() or node_validator()
    if validator is None:
        print("validate_openapi: no OpenAPI validator: python3 has no openapi_spec_validator and "
              f"{NODE_VALIDATOR} is missing; run deploy/install-deps.sh as root", file=sys.stderr)
        return 1
    name, check = validator
    failure = check(doc)
    if failure:
        print(f"validate_openapi: {sys.argv[1]} is not a valid OpenAPI 3.0 description ({name}): {failure}",
              file=sys.stderr)
        return 1
    # The faults the validator must find.
    faults = []
    in_body = copy.deepcopy(doc)
    in_body["paths"]["/v1/sessions/{session_id}"]["get"]["parameters"][0]["in"] = "body"  # OpenAPI 2.0's
    faults.append(("a parameter of GET /v1/sessions/{session_id} in the body", in_body))
    unanswered = copy.deepcopy(doc)
    del unanswered["paths"]["/healthz"]["get"]["responses"]
    faults.append(("GET /healthz without its responses", unanswered))
    for what, faulty in faults:
        if check(faulty) is None:
            print(f"validate_openapi: {name} accepted a faulty description ({what})", file=sys.stderr)
            return 1
    print(f"validate_openapi: {sys.argv[1]} is valid OpenAPI {doc['openapi']} ({name}: "
          f"{sum(len(v) for v in doc['paths'].values())} operations, {len(doc['components']['schemas'])} "
          f"schemas); the {len(faults)} faulty copies were refused")
    return 0


if __name__ == "__main__":
    sys.exit(main())
