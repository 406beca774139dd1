"""footpath's message contracts: types (`messages`), packed arrays (`arrays`), key expressions
(`keys`) and the wire codec (`codec`). Every process shares only this package and the runtime."""
