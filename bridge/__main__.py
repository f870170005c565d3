"""`python -m bridge`: see bridge/cli.py; `python -m bridge --node ...`: one aircraft's companion
computer in a swarm of them, see bridge/node_cli.py."""

import sys

if __name__ == "__main__":
    if sys.argv[1:2] == ["--node"]:
        from bridge.node_cli import main as node_main

        sys.exit(node_main(sys.argv[2:]))
    from bridge.cli import main

    sys.exit(main())
