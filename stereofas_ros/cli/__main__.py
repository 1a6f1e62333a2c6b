from stereofas_ros.cli import main

raise SystemExit(main())
