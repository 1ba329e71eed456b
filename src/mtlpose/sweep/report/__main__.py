from mtlpose.sweep.report import main

main()
