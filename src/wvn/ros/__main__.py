"""``python -m wvn.ros``: run the ``wvn-ros2`` node."""

from wvn.ros.main import main

raise SystemExit(main())
