"""Running `remus-jax` in the test process, as the tests of its commands do."""

from experiments.cli import main


def attempt_printing(argv, capsys):
    """(exit status, stdout, stderr) of a command, whether main returns or the parser exits."""
    try:
        status = main([str(a) for a in argv])
    except SystemExit as exit_:
        status = exit_.code
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def attempt(argv, capsys):
    """(exit status, stderr) of a command, whether main returns or the parser exits."""
    status, _, err = attempt_printing(argv, capsys)
    return status, err
