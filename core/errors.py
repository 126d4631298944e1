"""Errors the core raises for bad input, with enough context to act on."""


class InputError(ValueError):
    """Bad input: names the file, the field (or frame), what was found and what was expected.

    Commands turn it into exit code 2 and a one-line message.
    """

    def __init__(self, message, path=None, field=None):
        self.path = str(path) if path is not None else None
        self.field = field
        where = []
        if self.path:
            where.append(self.path)
        if field:
            where.append(f"field '{field}'")
        prefix = (": ".join([", ".join(where), ""]) if where else "")
        super().__init__(prefix + message)
